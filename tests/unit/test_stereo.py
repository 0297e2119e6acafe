"""Semi-global matching and stereo back-projection (common/kernels/stereo.py) on synthetic rectified pairs.

Accuracy on real pairs with ground truth (Middlebury Aloe, Motorcycle) is in tests/accuracy/test_real_data.py.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from common.errors import InvalidInput
from common.kernels.stereo import sgbm_disparity, stereo_to_points, to_gray

H, W, SHIFT = 120, 240, 24
F, B = 300.0, 0.1
K = np.array([[F, 0.0, W / 2], [0.0, F, H / 2], [0.0, 0.0, 1.0]])


def textured_pair(shift: int = SHIFT, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """A fronto-parallel random texture seen with a constant disparity of ``shift`` px (RGB)."""
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.integers(0, 256, (H, W + shift), dtype=np.uint8), (3, 3), 0)
    left = base[:, :W]
    right = base[:, shift:]  # texel j is at u = j on the left, u = j - shift on the right: d = shift
    return np.repeat(left[..., None], 3, axis=2), np.repeat(right[..., None], 3, axis=2)


def test_constant_shift_gives_that_disparity() -> None:
    left, right = textured_pair()
    disp = sgbm_disparity(left, right, num_disparities=48, block_size=5)
    assert disp.shape == (H, W) and disp.dtype == np.float32
    valid = np.isfinite(disp)
    assert valid.mean() > 0.7
    assert abs(float(np.median(disp[valid])) - SHIFT) < 0.1
    assert (np.abs(disp[valid] - SHIFT) < 1.0).mean() > 0.98


def test_unmatched_pixels_are_nan_not_zero() -> None:
    left, right = textured_pair()
    disp = sgbm_disparity(left, right, num_disparities=48, block_size=5)
    assert np.isnan(disp[:, :40]).all()  # the search range leaves the image on the left border
    assert not (disp < 0).any()  # OpenCV's fixed-point "invalid" (-16) never leaks out as a value


def test_rgb_is_matched_as_its_grey_image() -> None:
    left, right = textured_pair()
    left[..., 0] //= 2  # make the channels differ
    grey = sgbm_disparity(cv2.cvtColor(left, cv2.COLOR_RGB2GRAY), cv2.cvtColor(right, cv2.COLOR_RGB2GRAY), 48, 5)
    np.testing.assert_array_equal(sgbm_disparity(left, right, 48, 5), grey)
    assert to_gray(left[..., :1], "left").shape == (H, W)


@pytest.mark.parametrize("kwargs", [{"num_disparities": 40}, {"block_size": 4}, {"mode": "fast"}])
def test_bad_parameters_are_rejected(kwargs: dict[str, object]) -> None:
    left, right = textured_pair()
    with pytest.raises(InvalidInput):
        sgbm_disparity(left, right, **kwargs)  # type: ignore[arg-type]


def test_bad_images_are_rejected() -> None:
    left, right = textured_pair()
    with pytest.raises(InvalidInput, match="differs"):
        sgbm_disparity(left, right[:, :-1])
    with pytest.raises(InvalidInput, match="dtype"):
        sgbm_disparity(left.astype(np.float32), right)
    with pytest.raises(InvalidInput, match="shape"):
        sgbm_disparity(left[..., :2], right[..., :2])


def test_points_lie_on_the_plane_of_the_disparity() -> None:
    left, right = textured_pair()
    pts = stereo_to_points(left, right, K, B, num_disparities=48, block_size=5)
    z_expected = F * B / SHIFT  # 1.25 m
    assert pts.dtype == np.float32 and pts.shape[1] == 3 and len(pts) > 0.7 * H * W
    assert abs(float(np.median(pts[:, 2])) - z_expected) < 0.01
    # Optical frame: x right of the principal point, y down.
    u_max = W - 1 - W / 2
    assert pts[:, 0].max() <= z_expected * u_max / F * 1.05 and pts[:, 1].min() < 0 < pts[:, 1].max()


def test_doffs_and_max_depth_apply() -> None:
    left, right = textured_pair()
    near = stereo_to_points(left, right, K, B, doffs_px=6.0, num_disparities=48, block_size=5)
    assert abs(float(np.median(near[:, 2])) - F * B / (SHIFT + 6.0)) < 0.01
    assert len(stereo_to_points(left, right, K, B, max_depth_m=1.0, num_disparities=48, block_size=5)) == 0
    with pytest.raises(InvalidInput):
        stereo_to_points(left, right, K, B, max_depth_m=0.0)


@pytest.mark.parametrize("width", [1, 16, 64])
def test_a_pair_narrower_than_the_search_range_is_rejected_not_crashed(width: int) -> None:
    img = np.zeros((8, width), np.uint8)
    with pytest.raises(InvalidInput, match="wide"):
        sgbm_disparity(img, img, num_disparities=64, block_size=5)
    assert sgbm_disparity(np.zeros((8, 65), np.uint8), np.zeros((8, 65), np.uint8), 64, 5).shape == (8, 65)
