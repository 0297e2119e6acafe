"""The ray caster, the simulated LiDAR and cameras against hand-computed ranges, depths and colours."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.classes import COLORS_RGB, TerrainClass
from common.geometry import R_BODY_OPTICAL, rot_y, rot_z, transform_points, translation
from services.sim import course as C
from services.sim.camera import CameraModel, render
from services.sim.lidar import RADII, Vlp16, lidar_scan
from services.sim.raycast import cast, radii
from services.sim.rig import camera_mount
from services.sim.terrain import Terrain, course_geometry
from services.sim.world import Scene, World, default_world

#: A person off the course, for synthetic worlds.
AWAY = C.Walker((40.0, 40.0), (40.0, 41.0))
BOX = (8.0, 8.5, -0.5, 0.5, 0.6)  # x0, x1, y0, y1, height [m]: an object box


def synthetic(cls: TerrainClass = TerrainClass.ASPHALT_ROAD, box: bool = False,
              albedo_seed: int | None = None) -> Scene:
    """Flat ground z = 0 over the course grid, optionally with the object box :data:`BOX` and a random albedo."""
    g = course_geometry(0.02)
    h = np.zeros(g.shape, np.float32)
    c = np.full(g.shape, np.uint8(cls), np.uint8)
    if box:
        x, y = g.cell_centers()
        x0, x1, y0, y1, top = BOX
        inside = (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
        h[inside], c[inside] = top, TerrainClass.OBJECTS
    albedo = np.zeros(g.shape, np.int8)
    if albedo_seed is not None:
        albedo = np.random.default_rng(albedo_seed).integers(-127, 128, g.shape).astype(np.int8)
    t = Terrain(g, h, h.copy(), c, albedo, h.copy(), ())
    return World(t, AWAY).scene()


def unit(*v: float) -> np.ndarray:
    a = np.asarray(v, np.float64)
    return a / np.linalg.norm(a)


def cast_one(scene: Scene, origin: tuple[float, float, float], direction: np.ndarray) -> tuple[float, int]:
    hits = cast(scene.field, np.asarray(origin), direction[None, :], RADII, math.radians(0.2), 100.0)
    cls = int(scene.field.classes.ravel()[hits.cell[0]]) if hits.cell[0] >= 0 else 255
    return float(hits.t[0]), cls


# --- ray casting ---------------------------------------------------------------------------------

def test_downward_ray_hits_the_ground_at_its_height() -> None:
    t, cls = cast_one(synthetic(), (5.0, 0.0, 2.0), unit(0, 0, -1))
    assert t == pytest.approx(2.0, abs=1e-5) and cls == TerrainClass.ASPHALT_ROAD


@pytest.mark.parametrize("elev_deg", [-1.0, -5.0, -15.0, -45.0, -80.0])
def test_oblique_rays_hit_flat_ground_at_the_hand_range(elev_deg: float) -> None:
    e = math.radians(elev_deg)
    t, _ = cast_one(synthetic(), (2.0, -3.0, 0.8), np.array([math.cos(e) * 0.6, math.cos(e) * 0.8, math.sin(e)]))
    assert t == pytest.approx(0.8 / math.sin(-e), rel=1e-5)


def test_horizontal_ray_hits_the_box_face_and_a_higher_one_passes_over() -> None:
    scene = synthetic(box=True)
    t, cls = cast_one(scene, (5.0, 0.0, 0.3), unit(1, 0, 0))
    assert t == pytest.approx(3.0, abs=0.005) and cls == TerrainClass.OBJECTS
    t, cls = cast_one(scene, (5.0, 0.0, 0.7), unit(1, 0, 0))
    assert math.isnan(t) and cls == 255


def test_ray_down_onto_the_box_top_stops_there() -> None:
    t, cls = cast_one(synthetic(box=True), (8.25, 0.0, 2.0), unit(0.1, 0, -1))
    assert t == pytest.approx(1.4 / math.cos(math.atan(0.1)), rel=1e-5) and cls == TerrainClass.OBJECTS


def test_hits_beyond_max_range_are_misses_and_the_ground_continues_outside_the_course() -> None:
    scene = synthetic()
    d = unit(1, 0, -0.01)
    hits = cast(scene.field, np.array([5.0, 0.0, 1.0]), d[None, :], RADII, math.radians(0.2), 50.0)
    assert np.isnan(hits.t[0]) and hits.cell[0] == -1
    hits = cast(scene.field, np.array([5.0, 0.0, 1.0]), d[None, :], RADII, math.radians(0.2), 200.0)
    assert hits.t[0] == pytest.approx(1.0 / 0.01 * math.sqrt(1 + 1e-4), rel=1e-4)


def test_vertical_rays_agree_with_the_true_heights_and_classes() -> None:
    world = default_world(0)
    scene = world.scene()
    rng = np.random.default_rng(1)
    x, y = rng.uniform(0.1, 19.9, 40), rng.uniform(-5.9, 5.9, 40)
    for xi, yi in zip(x, y, strict=True):
        hits = cast(scene.field, np.array([xi, yi, 5.0]), np.array([[0.0, 0.0, -1.0]]), RADII, 0.01, 100.0)
        assert 5.0 - hits.t[0] == pytest.approx(float(world.height_at(xi, yi)), abs=1e-5)
        assert scene.field.classes.ravel()[hits.cell[0]] == world.class_at(xi, yi)


def test_radii_step_by_cells_near_and_grow_far() -> None:
    r = radii(0.1, 24.0, 0.02, 0.01)
    steps = np.diff(r)
    assert r[0] == pytest.approx(0.1) and r[-1] >= 24.0
    assert np.allclose(steps[r[:-1] < 1.9], 0.02, atol=1e-5)
    assert np.allclose(steps[r[:-1] > 3.0] / r[:-1][r[:-1] > 3.0], 0.01, rtol=1e-3)


# --- LiDAR -----------------------------------------------------------------------------------------

def test_lidar_over_flat_ground_sees_it_at_z_zero_within_noise() -> None:
    lidar = Vlp16()
    T = translation(5.0, 0.0, 0.8)
    scan = lidar_scan(synthetic(), T, lidar, np.random.default_rng(1))
    # the 8 beams below the horizon (-15..-1 deg) all hit; the 8 above see nothing
    assert scan.points.dtype == np.float32 and scan.points.shape == (8 * 1800, 3)
    assert set(np.unique(scan.ring).tolist()) == set(range(8))
    z = transform_points(T, scan.points)[:, 2]
    # range noise moves a point along its beam: z by sigma * sin(elevation) <= sigma * sin(15 deg)
    assert np.max(np.abs(z)) < 5 * lidar.range_sigma_m * math.sin(math.radians(15.0))
    assert abs(float(np.mean(z))) < 1e-3
    r = np.linalg.norm(scan.points.astype(np.float64), axis=1)
    r_true = 0.8 / np.abs(scan.points[:, 2] / r)
    assert np.std(r - r_true) == pytest.approx(lidar.range_sigma_m, rel=0.05)


def test_lidar_on_the_flat_asphalt_patch_sees_its_true_heights() -> None:
    world = default_world(0)
    p = next(q for q in world.patches() if q.name == "flat_asphalt")
    # the lowest beams reach the ground 3-4 m away: stand 3 m before the patch
    cx, cy = p.rect.x0 - 2.5, p.rect.center[1]
    T = translation(cx, cy, float(world.height_at(cx, cy)) + 0.8) @ rot_z(0.3)
    scan = lidar_scan(world.scene(), T, Vlp16(), np.random.default_rng(2))
    pts = transform_points(T, scan.points).astype(np.float64)
    on = ((pts[:, 0] > p.rect.x0 + 0.1) & (pts[:, 0] < p.rect.x1 - 0.1) & (pts[:, 1] > p.rect.y0 + 0.1)
          & (pts[:, 1] < p.rect.y1 - 0.1))
    dz = pts[on, 2] - world.height_at(pts[on, 0], pts[on, 1])
    assert on.sum() > 300 and np.max(np.abs(dz)) < 0.05 and abs(float(np.mean(dz))) < 0.003


def test_a_full_scan_has_vlp16_size() -> None:
    lidar = Vlp16()
    assert lidar.directions.shape == (16 * 1800, 3)
    el = np.degrees(np.arcsin(lidar.directions[:16, 2]))
    assert el == pytest.approx(np.linspace(-15.0, 15.0, 16))


# --- camera ---------------------------------------------------------------------------------------

def looking_down(height: float) -> np.ndarray:
    return translation(5.0, 0.0, height) @ rot_y(math.pi / 2) @ R_BODY_OPTICAL  # optical z = -z of odom


def test_camera_looking_down_sees_constant_depth_with_stereo_noise() -> None:
    cam = CameraModel()
    frame = render(synthetic(), looking_down(2.0), cam, np.random.default_rng(3))
    sigma = 2.0**2 * cam.disparity_sigma_px / (cam.focal_px * cam.baseline_m)
    assert np.all(np.isfinite(frame.depth))
    assert float(np.mean(frame.depth)) == pytest.approx(2.0, abs=1e-3)
    assert float(np.std(frame.depth)) == pytest.approx(sigma, rel=0.05)
    assert abs(float(frame.depth[120, 160]) - 2.0) < 5 * sigma
    assert np.all(frame.class_ids == TerrainClass.ASPHALT_ROAD)


def test_mounted_camera_centre_depth_is_the_hand_value() -> None:
    # the optical axis from 0.6 m pitched 20 deg down meets the ground 0.6 / sin(20 deg) away
    cam = CameraModel()
    T = translation(5.0, 0.0, 0.0) @ camera_mount("front")
    frame = render(synthetic(), T, cam, np.random.default_rng(4))
    z = 0.6 / math.sin(math.radians(20.0))
    assert float(frame.depth[120, 160]) == pytest.approx(z, abs=5 * float(cam.sigma_z(np.array(z))))
    assert frame.class_ids[0, 160] == TerrainClass.SKY and np.isnan(frame.depth[0, 160])


def test_depth_is_dropped_beyond_ten_metres_and_below_the_minimum() -> None:
    cam = CameraModel()
    frame = render(synthetic(), translation(5.0, 0.0, 0.0) @ camera_mount("front"), cam, np.random.default_rng(5))
    ground = frame.class_ids != TerrainClass.SKY  # asphalt, and the lawn outside the course
    assert np.nanmax(frame.depth) <= cam.max_depth_m
    assert np.any(ground & np.isnan(frame.depth))  # far ground near the horizon has no depth
    assert np.all(np.isnan(frame.depth[~ground]))
    near = render(synthetic(), looking_down(0.25), cam, np.random.default_rng(5))
    assert np.all(np.isnan(near.depth))  # 0.25 m is below the 0.3 m minimum


def test_rgb_matches_the_class_colours_within_texture_light_and_noise() -> None:
    world = default_world(0)
    cam = CameraModel()
    T = translation(17.5, -1.8, 0.0) @ rot_z(math.pi - 0.2) @ camera_mount("front")  # person, barrel, house
    for brightness in (0.96, 1.04):
        frame = render(world.scene(), T, cam, np.random.default_rng(6), brightness=brightness)
        diff = frame.rgb.astype(np.int16) - np.asarray(COLORS_RGB, np.int16)[frame.class_ids]
        assert np.max(np.abs(diff)) <= 21 and np.std(diff) > 2  # textured, but close to the colour
        colors = np.asarray(COLORS_RGB, np.float32)
        nearest = np.argmin(((frame.rgb[..., None, :].astype(np.float32) - colors) ** 2).sum(-1), axis=-1)
        assert np.mean(nearest == frame.class_ids) > 0.999  # a nearest-colour classifier stays exact
    assert len(np.unique(frame.class_ids)) >= 5


def test_the_texture_is_fixed_to_the_world() -> None:
    scene = synthetic(albedo_seed=1)
    cam = CameraModel(pixel_noise_levels=0)
    T = looking_down(1.0)
    a = render(scene, T, cam, np.random.default_rng(7))
    shifted = render(scene, translation(0.2, 0.0, 0.0) @ T, cam, np.random.default_rng(8))
    # looking straight down from 1 m (image down = -x), moving 20 cm along +x moves the ground 40 px down
    same = np.all(a.rgb[60:180, 100:220] == shifted.rgb[100:220, 100:220], axis=-1)
    assert np.mean(same) > 0.98


def test_a_right_image_a_baseline_away_has_the_stereo_disparity() -> None:
    scene = synthetic(albedo_seed=2)
    cam = CameraModel(pixel_noise_levels=0)
    T = looking_down(1.5)
    left = render(scene, T, cam, np.random.default_rng(9)).rgb.astype(np.float32).mean(-1)
    right = render(scene, T @ translation(cam.baseline_m, 0, 0), cam, np.random.default_rng(9)).rgb
    right = right.astype(np.float32).mean(-1)
    expected = cam.focal_px * cam.baseline_m / 1.5  # 16 px
    errors = [np.mean(np.abs(left[60:180, 60 + d:260 + d] - right[60:180, 60:260])) for d in range(30)]
    assert int(np.argmin(errors)) == pytest.approx(expected, abs=1)
