"""Pinhole projection, back-projection and disparity (common/kernels/projection.py)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from common.errors import InvalidInput
from common.geometry import R_BODY_OPTICAL, rot_y, translation
from common.kernels.projection import (
    depth_to_points,
    disparity_to_depth,
    project,
    project_to_image,
    to_camera,
)

FX, FY, CX, CY = 500.0, 400.0, 320.0, 240.0
K = np.array([[FX, 0.0, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]])
HW = (480, 640)
NO_DIST = np.zeros(5)


def test_point_projects_to_its_hand_computed_pixel() -> None:
    uv, in_front = project(np.array([[0.5, -0.2, 2.0]]), K, NO_DIST)
    # u = fx X/Z + cx = 500 * 0.25 + 320; v = fy Y/Z + cy = 400 * -0.1 + 240.
    np.testing.assert_allclose(uv, [[445.0, 200.0]], atol=1e-12)
    assert in_front.tolist() == [True]


def test_distorted_projection_matches_cv2_project_points() -> None:
    rng = np.random.default_rng(11)
    n = 200
    pts = np.column_stack((rng.uniform(-1.5, 1.5, n), rng.uniform(-1.0, 1.0, n), rng.uniform(1.0, 6.0, n)))
    dist = np.array([-0.28, 0.07, 1.2e-3, -8e-4, -0.01])
    uv, in_front = project(pts, K, dist)
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, dist)
    assert in_front.all()
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-9)


def test_points_behind_or_at_the_camera_are_not_in_front() -> None:
    uv, in_front = project(np.array([[0.0, 0.0, -1.0], [0.1, 0.0, 0.0], [0.0, 0.0, 1.0]]), K, None)
    assert in_front.tolist() == [False, False, True]
    assert np.all(np.isnan(uv[:2]))
    p = project_to_image(np.array([[0.0, 0.0, -1.0]]), K, NO_DIST, np.eye(4), HW)
    assert not p.valid[0] and p.col[0] == -1 and p.row[0] == -1 and p.depth_m[0] == -1.0


def test_points_outside_the_image_are_invalid() -> None:
    # Z = 1: u = 500 X + 320, v = 400 Y + 240. X = -0.64 -> u = 0 (inside); X = 0.639 -> u = 639.5 -> col 640
    # (out); Y = 0.6 -> row 480 (out); Y = -0.61 -> v = -4 (out).
    pts = np.array(
        [[-0.64, 0.0, 1.0], [0.639, 0.0, 1.0], [0.0, 0.6, 1.0], [0.0, -0.61, 1.0], [0.2, 0.1, 1.0]]
    )
    p = project_to_image(pts, K, NO_DIST, np.eye(4), HW)
    assert p.valid.tolist() == [True, False, False, False, True]
    assert p.col.tolist() == [0, -1, -1, -1, 420]
    assert p.row.tolist() == [240, -1, -1, -1, 280]
    np.testing.assert_allclose(p.depth_m, 1.0)


def test_pitched_camera_above_ground_sees_ground_points_at_hand_computed_pixels() -> None:
    # Camera 1 m above the odom origin, looking along +x, pitched down 30 deg.
    T = translation(0.0, 0.0, 1.0) @ rot_y(math.radians(30.0)) @ R_BODY_OPTICAL
    ground = np.array([
        [math.sqrt(3.0), 0.0, 0.0],  # on the optical axis: 1 m / tan(30 deg) ahead
        [1.0, 0.0, 0.0],  # 45 deg below horizontal = 15 deg below the axis
        [math.sqrt(3.0), 0.5, 0.0],  # 0.5 m to the left of the axis point, at depth 2 m
    ])
    p = project_to_image(ground, K, NO_DIST, T, HW)
    np.testing.assert_allclose(p.u, [CX, CX, CX - FX * 0.5 / 2.0], atol=1e-9)
    np.testing.assert_allclose(p.v, [CY, CY + FY * math.tan(math.radians(15.0)), CY], atol=1e-9)
    # The 45 deg point is sqrt(2) m away, 15 deg off the axis.
    depth_45 = math.sqrt(2.0) * math.cos(math.radians(15.0))
    np.testing.assert_allclose(p.depth_m, [2.0, depth_45, 2.0], atol=1e-12)
    assert p.valid.all()


def test_to_camera_inverts_the_pose() -> None:
    T = translation(1.0, -2.0, 0.5) @ rot_y(0.3) @ R_BODY_OPTICAL
    cam = np.array([[0.1, 0.2, 3.0], [-1.0, 0.5, 0.7]])
    odom = cam @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(to_camera(odom, T), cam, atol=1e-12)
    with pytest.raises(InvalidInput):
        to_camera(odom, np.full((4, 4), np.nan))


@pytest.mark.parametrize("stride", [1, 3])
def test_depth_to_points_inverts_projection(stride: int) -> None:
    rng = np.random.default_rng(2)
    depth = rng.uniform(0.3, 4.0, (48, 64)).astype(np.float32)
    k = np.array([[60.0, 0.0, 31.5], [0.0, 62.0, 23.5], [0.0, 0.0, 1.0]])
    pts = depth_to_points(depth, k, stride=stride)
    rows, cols = np.mgrid[0:48:stride, 0:64:stride]
    assert pts.dtype == np.float32 and pts.shape == (rows.size, 3)
    uv, in_front = project(pts, k, None)
    assert in_front.all()
    np.testing.assert_allclose(uv[:, 0], cols.ravel(), atol=1e-3)
    np.testing.assert_allclose(uv[:, 1], rows.ravel(), atol=1e-3)
    np.testing.assert_allclose(pts[:, 2], depth[::stride, ::stride].ravel())


def test_depth_to_points_skips_missing_depths_and_honours_max_range() -> None:
    depth = np.array([[0.0, np.nan, np.inf], [-1.0, 1.0, 5.0]], np.float32)
    k = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    pts = depth_to_points(depth, k)
    # Pixel (row 1, col 1): x_n = 0, y_n = 1 -> (0, 1, 1); (row 1, col 2): (1, 1, 1) * 5.
    np.testing.assert_allclose(pts, [[0.0, 1.0, 1.0], [5.0, 5.0, 5.0]])
    np.testing.assert_allclose(depth_to_points(depth, k, max_range_m=2.0), [[0.0, 1.0, 1.0]])


def test_disparity_to_depth_uses_middlebury_motorcycle_calibration() -> None:
    f, b, doffs = 994.978, 0.193001, 31.086
    d = np.array([100.0, 0.0, -31.086, -40.0, np.nan, np.inf], np.float32)
    z = disparity_to_depth(d, f, b, doffs)
    assert z.dtype == np.float32
    assert z[0] == pytest.approx(f * b / (100.0 + doffs), rel=1e-6)
    assert z[0] == pytest.approx(1.46493, abs=1e-5)
    assert z[1] == pytest.approx(f * b / doffs, rel=1e-6)
    assert np.all(np.isnan(z[2:]))
