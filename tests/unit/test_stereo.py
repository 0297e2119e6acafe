"""Semi-global matching and stereo back-projection (common/kernels/stereo.py) on synthetic rectified pairs.

Accuracy on real pairs with ground truth (Middlebury Aloe, Motorcycle) is in tests/accuracy/test_real_data.py.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from common.errors import InvalidInput
from common.kernels.stereo import reliable_disparity, sgbm_disparity, stereo_to_points, to_gray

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


def test_matches_in_flat_patches_are_dropped_and_noisy_ones_less_certain() -> None:
    left, _ = textured_pair()
    left = left.copy()
    left[:, :60] = 128  # a flat, untextured band: a match there could be anywhere along the row
    disp = np.full((H, W), float(SHIFT), np.float32)
    disp[50:53, 150:153] += np.array([[0, 3, 0], [-3, 0, 3], [0, -3, 0]], np.float32)  # a disagreeing blob
    kept, sigma = reliable_disparity(disp, left, block_size=5, min_texture=2.0, sigma_px=0.5)
    assert np.isnan(kept[:, :57]).all() and np.isfinite(kept[:, 70:]).all()
    assert np.isnan(sigma[:, :57]).all()
    assert float(sigma[20, 100]) == pytest.approx(0.5)  # smooth disparity: the base deviation
    assert float(sigma[51, 151]) > 2.0  # its neighbours disagree by 3 px


def test_reliable_disparity_rejects_a_shape_mismatch() -> None:
    left, _ = textured_pair()
    with pytest.raises(InvalidInput):
        reliable_disparity(np.zeros((H, W - 1), np.float32), left, 5, 2.0, 0.5)


def test_a_pair_becomes_points_with_a_variance_per_disparity_and_a_range_limit() -> None:
    from common.messages import StereoPair
    from services.mapper.pipeline import from_stereo
    from services.mapper.settings import MapperParams

    left, right = textured_pair()  # Z = F B / 24 = 1.25 m everywhere
    pair = StereoPair(stamp_ns=1, frame_id="camera_front", camera="front", left=left, right=right, K=K,
                      baseline_m=B, T_odom_camera=np.eye(4))
    p = MapperParams(sgbm_num_disparities=48, depth_stride=1)
    m = from_stereo(pair, p)
    assert len(m.points) > 0.5 * H * W and m.kind == "stereo"
    assert np.allclose(m.points[:, 2], F * B / SHIFT, atol=0.05)
    # the variance follows the matcher's disparity deviation: twice the deviation, four times the variance
    wide = from_stereo(pair, p.model_copy(update={"sgbm_disparity_sigma_px": 2 * p.sgbm_disparity_sigma_px}))
    assert float(np.median(wide.variance) / np.median(m.variance)) == pytest.approx(4.0, rel=0.15)
    assert len(from_stereo(pair, p.model_copy(update={"sgbm_max_range_m": 1.0})).points) == 0
