"""The synthetic world: exact ray hits against hand-computed ranges, sensor models, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.classes import COLORS_RGB, UNKNOWN, TerrainClass
from common.geometry import R_BODY_OPTICAL, check_rigid, rot_y, transform_points, translation
from services.sim.service import Ticker
from services.sim.world import (
    StereoDepth,
    Trajectory,
    Vlp16,
    World,
    camera_intrinsics,
    camera_mount,
    class_at,
    default_world,
    height_at,
    lidar_mount,
    lidar_scan,
    raycast,
    render_camera,
)

HW = (240, 320)


def unit(*v: float) -> np.ndarray:
    a = np.asarray(v, np.float64)
    return a / np.linalg.norm(a)


def cast_one(origin: tuple[float, float, float], direction: np.ndarray,
             world: World | None = None) -> tuple[float, int]:
    t, cls = raycast(world or default_world(), np.asarray(origin), direction[None, :], 100.0)
    return float(t[0]), int(cls[0])


# --- primitives --------------------------------------------------------------------------------

def test_downward_ray_hits_ground_at_its_height() -> None:
    t, cls = cast_one((0.3, -4.0, 2.0), unit(0, 0, -1))
    assert t == pytest.approx(2.0, abs=1e-12)
    assert cls == TerrainClass.ASPHALT_ROAD


def test_oblique_ray_hits_ground_at_hand_range() -> None:
    t, _ = cast_one((0.0, 0.0, 1.0), unit(1, 0, -1))
    assert t == pytest.approx(math.sqrt(2.0), abs=1e-12)


def test_horizontal_ray_hits_box_side() -> None:
    # box x 2.5..3.5, y 1..2, z 0..0.5; ray along +x at y = 1.5, z = 0.25
    t, cls = cast_one((0.0, 1.5, 0.25), unit(1, 0, 0))
    assert t == pytest.approx(2.5, abs=1e-12)
    assert cls == TerrainClass.OBJECTS


def test_oblique_ray_hits_box_top() -> None:
    # from (0, 1.5, 1) towards (6, 1.5, 0): z = 1 - x / 6 reaches the top (0.5) at x = 3, inside the box
    t, cls = cast_one((0.0, 1.5, 1.0), unit(6, 0, -1))
    assert t == pytest.approx(math.hypot(3.0, 0.5), abs=1e-12)
    assert cls == TerrainClass.OBJECTS


def test_ramp_height_at_its_middle_is_half() -> None:
    # ramp x 2..4, y -2.5..-1, height 0.3
    assert float(height_at(default_world(), 3.0, -1.75)) == pytest.approx(0.15)
    assert int(class_at(default_world(), 3.0, -1.75)) == TerrainClass.ROUGH_ROAD


def test_height_and_class_of_ground_and_box_top() -> None:
    x, y = np.array([0.0, 3.0, 3.9]), np.array([0.0, 1.5, -1.75])
    np.testing.assert_allclose(height_at(default_world(), x, y), [0.0, 0.5, 0.3 * 1.9 / 2.0])
    assert class_at(default_world(), x, y).tolist() == [TerrainClass.ASPHALT_ROAD, TerrainClass.OBJECTS,
                                                         TerrainClass.ROUGH_ROAD]


def test_downward_ray_hits_ramp_top() -> None:
    t, cls = cast_one((3.0, -1.75, 2.0), unit(0, 0, -1))
    assert t == pytest.approx(2.0 - 0.15, abs=1e-12)
    assert cls == TerrainClass.ROUGH_ROAD


def test_ramp_back_and_side_faces_block_rays() -> None:
    t_back, cls_back = cast_one((5.0, -1.75, 0.1), unit(-1, 0, 0))
    assert (t_back, cls_back) == (pytest.approx(1.0, abs=1e-12), TerrainClass.ROUGH_ROAD)
    # side face y = -1 at x = 3 is 0.15 m tall: a ray at z = 0.05 along -y hits it
    t_side, _ = cast_one((3.0, 0.0, 0.05), unit(0, -1, 0))
    assert t_side == pytest.approx(1.0, abs=1e-12)


def test_ray_over_everything_is_a_miss() -> None:
    t, cls = cast_one((0.0, -1.75, 0.5), unit(1, 0, 0))
    assert math.isnan(t)
    assert cls == UNKNOWN


def test_hits_beyond_max_range_are_misses() -> None:
    t, cls = raycast(World(), np.array([0.0, 0.0, 1.0]), unit(1, 0, -0.01)[None, :], 50.0)
    assert np.isnan(t[0]) and cls[0] == UNKNOWN


def test_vertical_rays_agree_with_height_and_class_maps() -> None:
    world = default_world()
    x, y = np.meshgrid(np.linspace(-4.0, 4.5, 86), np.linspace(-3.0, 3.0, 61), indexing="ij")
    origins = np.stack([x.ravel(), y.ravel(), np.full(x.size, 5.0)], axis=1)
    dirs = np.tile([0.0, 0.0, -1.0], (x.size, 1))
    t, cls = raycast(world, origins, dirs, 100.0)
    np.testing.assert_allclose(5.0 - t, height_at(world, x.ravel(), y.ravel()), atol=1e-9)
    assert np.array_equal(cls, class_at(world, x.ravel(), y.ravel()))


# --- LiDAR -------------------------------------------------------------------------------------

def test_lidar_over_flat_ground_sees_the_ground_only() -> None:
    params = Vlp16()
    T = translation(0.0, 0.0, 0.8)
    pts = lidar_scan(World(), T, params, np.random.default_rng(1))
    # the 8 beams below the horizon (-15..-1 deg) all hit within 100 m (the -1 deg beam at 45.8 m)
    n_azimuth = round(360.0 / params.azimuth_step_deg)
    assert pts.dtype == np.float32 and pts.shape == (8 * n_azimuth, 3)
    z_odom = transform_points(T, pts)[:, 2]
    # range noise 0.03 m moves a point along its beam, so z by at most sigma * sin(15 deg) per sigma
    assert np.max(np.abs(z_odom)) < 5 * params.range_sigma_m
    assert abs(float(np.mean(z_odom))) < 1e-3


def test_lidar_range_noise_has_the_configured_sigma() -> None:
    params = Vlp16()
    pts = lidar_scan(World(), translation(0.0, 0.0, 0.8), params, np.random.default_rng(2))
    r = np.linalg.norm(pts.astype(np.float64), axis=1)
    r_true = 0.8 / np.abs(pts[:, 2] / r)  # exact range along each beam to z = -0.8 in the sensor frame
    assert np.std(r - r_true) == pytest.approx(params.range_sigma_m, rel=0.1)


def test_lidar_scan_of_default_world_has_full_rate_point_count() -> None:
    pts = lidar_scan(default_world(), Trajectory().pose_at(0.0) @ lidar_mount(), Vlp16(),
                     np.random.default_rng(0))
    assert 7200 <= len(pts) <= 16 * 900
    assert len(lidar_scan(World(), translation(0, 0, 0.8), Vlp16(azimuth_step_deg=0.2),
                          np.random.default_rng(0))) == 8 * 1800


# --- camera ------------------------------------------------------------------------------------

def test_camera_looking_down_sees_constant_depth() -> None:
    height = 2.0
    T = translation(0.0, 0.0, height) @ rot_y(math.pi / 2) @ R_BODY_OPTICAL  # optical z = -z of odom
    K = camera_intrinsics()
    frame = render_camera(World(), T, K, HW, np.random.default_rng(3))
    sigma = height**2 * StereoDepth().disparity_sigma_px / (K[0, 0] * StereoDepth().baseline_m)
    assert abs(float(frame.depth[120, 160]) - height) < 5 * sigma
    assert np.all(np.isfinite(frame.depth))
    assert float(np.mean(frame.depth)) == pytest.approx(height, abs=1e-3)
    assert float(np.std(frame.depth)) == pytest.approx(sigma, rel=0.05)
    assert np.all(frame.class_ids == TerrainClass.ASPHALT_ROAD)


def test_mounted_camera_centre_pixel_depth_matches_pitch() -> None:
    # optical axis from (0.2, 0, 0.6) pitched 20 deg down meets the ground 0.6 / sin(20 deg) away
    frame = render_camera(World(), camera_mount(), camera_intrinsics(), HW, np.random.default_rng(4))
    z = 0.6 / math.sin(math.radians(20.0))
    assert float(frame.depth[120, 160]) == pytest.approx(z, abs=5 * z**2 * 0.15 / (200 * 0.12))
    assert frame.class_ids[0, 160] == TerrainClass.SKY and np.isnan(frame.depth[0, 160])


def test_depth_is_dropped_beyond_ten_metres() -> None:
    frame = render_camera(World(), camera_mount(), camera_intrinsics(), HW, np.random.default_rng(5))
    ground = frame.class_ids == TerrainClass.ASPHALT_ROAD
    assert np.nanmax(frame.depth) <= 10.0
    assert np.any(ground & np.isnan(frame.depth))  # ground far away near the horizon has no depth
    assert np.all(np.isnan(frame.depth[~ground]))


def test_rgb_matches_class_colours_within_texture() -> None:
    T = Trajectory().pose_at(0.0) @ camera_mount()
    frame = render_camera(default_world(), T, camera_intrinsics(), HW, np.random.default_rng(6), texture=12)
    assert frame.rgb.shape == (*HW, 3) and frame.rgb.dtype == np.uint8
    expected = np.asarray(COLORS_RGB, np.int16)[frame.class_ids]
    diff = frame.rgb.astype(np.int16) - expected
    assert np.max(np.abs(diff)) <= 12
    assert np.std(diff) > 3  # textured, not flat colour
    seen = set(np.unique(frame.class_ids).tolist())
    assert {TerrainClass.SKY, TerrainClass.ASPHALT_ROAD, TerrainClass.ROUGH_ROAD,
            TerrainClass.OBJECTS} <= seen


def test_same_seed_gives_identical_frames() -> None:
    world, pose = default_world(), Trajectory().pose_at(2.0)

    def once() -> tuple[np.ndarray, ...]:
        rng = np.random.default_rng(42)
        pts = lidar_scan(world, pose @ lidar_mount(), Vlp16(), rng)
        return (pts, *render_camera(world, pose @ camera_mount(), camera_intrinsics(), HW, rng))

    a, b = once(), once()
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x, y, equal_nan=True)
    c = render_camera(world, pose @ camera_mount(), camera_intrinsics(), HW, np.random.default_rng(43))
    assert not np.array_equal(a[1], c.rgb)


# --- trajectory and pacing ------------------------------------------------------------------------

def test_trajectory_is_rigid_and_moves_at_its_speed() -> None:
    traj = Trajectory()
    poses = [traj.pose_at(t) for t in np.arange(0.0, 32.0, 0.1)]
    for T in poses:
        check_rigid(T, "pose")
    steps = [np.linalg.norm(b[:3, 3] - a[:3, 3]) for a, b in zip(poses, poses[1:], strict=False)]
    assert np.allclose(steps, 0.03, rtol=1e-3)
    heading = poses[0][:3, 0]
    assert np.allclose(heading, [1.0, 0.0, 0.0]) and np.allclose(poses[0][:3, 3], [0.0, -1.5, 0.0])
    assert np.array_equal(traj.pose_at(7.3), traj.pose_at(7.3))


def test_default_loop_keeps_clear_of_obstacles() -> None:
    traj, world = Trajectory(), default_world()
    a = np.linspace(0.0, 2 * np.pi, 720)
    for margin in (0.0, 0.5):  # the path and a 0.5 m band either side of it
        r = traj.radius_m + np.array([-margin, margin])[:, None]
        assert np.all(height_at(world, r * np.cos(a), r * np.sin(a)) == 0.0)


def test_ticker_keeps_a_fixed_grid_and_skips_after_overruns() -> None:
    tick = Ticker(0.1, t0=100.0)
    assert tick.due(100.0) and tick.advance(100.02) == 0 and tick.next_s == pytest.approx(100.1)
    assert not tick.due(100.09)
    assert tick.advance(100.13) == 0 and tick.next_s == pytest.approx(100.2)  # late start, no drift
    assert tick.advance(100.45) == 2 and tick.next_s == pytest.approx(100.5)  # overran: skip, no burst
    assert tick.skipped == 2
