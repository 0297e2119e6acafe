"""The simulated course: every patch realises its nominal step/roughness/slope (measured from the true
heightfield with numpy), the hole, the obstacles, the walking person, determinism from the seed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.classes import TerrainClass
from services.sim import course as C
from services.sim.terrain import build_terrain, profile_knots
from services.sim.world import World, default_world

# Tolerances of the measured values against the nominal ones.
SLOPE_TOL_DEG = 0.1
ROUGHNESS_TOL = 0.02  # relative
STEP_TOL_M = 0.001
TABLE8 = {  # the paper's Table 8: step [cm], roughness [cm], slope [deg], and the class chosen for it
    "flat_asphalt": (0.0, 0.3, 0.5, TerrainClass.ASPHALT_ROAD),
    "packed_dirt_ruts": (1.0, 1.2, 2.0, TerrainClass.ROUGH_ROAD),
    "gravel": (2.0, 2.5, 4.0, TerrainClass.VERY_ROUGH_ROAD),
    "tufted_grass": (3.0, 3.0, 3.0, TerrainClass.LOW_GRASS),
    "ramp_edge_10cm": (10.0, 0.5, 5.0, TerrainClass.SMOOTH_ROAD),
    "stair_step_15cm": (15.0, 0.6, 0.0, TerrainClass.PAVEMENT),
}


@pytest.fixture(scope="module")
def world() -> World:
    return default_world(0)


def patch_cells(world: World, p: C.Patch) -> tuple[np.ndarray, ...]:
    """x, y, true height and relief [m] of the cells whose centres lie in the patch, as 2-D blocks."""
    g = world.geometry
    xs = g.origin_xy_m[0] + np.arange(g.shape[0]) * g.resolution_m
    ys = g.origin_xy_m[1] + np.arange(g.shape[1]) * g.resolution_m
    ix = np.flatnonzero((xs >= p.rect.x0) & (xs < p.rect.x1))
    iy = np.flatnonzero((ys >= p.rect.y0) & (ys < p.rect.y1))
    block = np.ix_(ix, iy)
    x, y = np.meshgrid(xs[ix], ys[iy], indexing="ij")
    return x, y, world.terrain.height_m[block].astype(np.float64), world.terrain.relief_m[block].astype(np.float64)


def measure(world: World, p: C.Patch) -> tuple[float, float, float]:
    """(slope [deg], roughness [m], step [m]) of a patch from its true heights.

    The relief (heights without texture) only tells the base cells from the feature cells: its plane
    gradient is the median cell difference (features are flat), its base level the median offset.
    Then, on the true heights: slope = least-squares plane through the base cells, roughness = std of
    their residuals, step = mean residual of the feature cells minus that of the base cells.
    """
    x, y, h, rel = patch_cells(world, p)
    res = world.geometry.resolution_m
    gx, gy = np.median(np.diff(rel, axis=0)) / res, np.median(np.diff(rel, axis=1)) / res
    flat = rel - gx * x - gy * y
    base = np.abs(flat - np.median(flat)) < 1e-3
    A = np.stack([x[base], y[base], np.ones(int(base.sum()))], axis=1)
    c = np.linalg.lstsq(A, h[base], rcond=None)[0]
    resid = h - (c[0] * x + c[1] * y + c[2])
    step = abs(resid[~base].mean() - resid[base].mean()) if (~base).any() else 0.0
    return math.degrees(math.atan(math.hypot(c[0], c[1]))), float(resid[base].std()), float(step)


def test_the_six_table8_surfaces_are_on_the_course_with_their_classes(world: World) -> None:
    got = {p.name: p for p in world.patches() if p.table8}
    assert set(got) == set(TABLE8)
    for name, (step_cm, rough_cm, slope_deg, cls) in TABLE8.items():
        p = got[name]
        assert (p.step_m, p.roughness_m, p.slope_deg, p.cls) == pytest.approx((step_cm / 100, rough_cm / 100,
                                                                                slope_deg, cls))
        cx, cy = p.rect.center
        assert int(world.class_at(cx, cy)) == cls


@pytest.mark.parametrize("name", [p.name for p in default_world(0).patches() if p.feature != "hole"])
def test_patch_heights_have_the_nominal_slope_roughness_and_step(world: World, name: str) -> None:
    p = next(q for q in world.patches() if q.name == name)
    slope, rough, step = measure(world, p)
    assert slope == pytest.approx(p.slope_deg, abs=SLOPE_TOL_DEG)
    assert rough == pytest.approx(p.roughness_m, rel=ROUGHNESS_TOL)
    assert step == pytest.approx(p.step_m, abs=STEP_TOL_M)


def test_patches_hold_at_one_centimetre_cells_too() -> None:
    w = World(build_terrain(0, 0.01))
    for name in ("gravel", "stair_step_15cm", "ramp_edge_10cm"):
        p = next(q for q in w.patches() if q.name == name)
        slope, rough, step = measure(w, p)
        assert (slope, rough, step) == pytest.approx((p.slope_deg, p.roughness_m, p.step_m),
                                                     abs=max(SLOPE_TOL_DEG, STEP_TOL_M))
        assert rough == pytest.approx(p.roughness_m, rel=ROUGHNESS_TOL)


def test_the_hole_is_30_cm_deep_and_60_cm_wide(world: World) -> None:
    hole = C.HOLE
    assert hole.rect.size == pytest.approx((0.6, 0.6))
    cx, cy = hole.rect.center
    a = np.linspace(-0.25, 0.25, 26)
    inside = world.height_at(cx + a[:, None], cy + a[None, :])
    ring_a = np.linspace(0.0, 2 * np.pi, 200, endpoint=False)
    ring = world.height_at(cx + 0.45 * np.cos(ring_a), cy + 0.45 * np.sin(ring_a))
    assert float(np.median(ring) - np.median(inside)) == pytest.approx(0.30, abs=0.005)
    assert np.all(world.class_at(cx + a, cy) == TerrainClass.MUD)


def test_obstacles_are_raised_blocks_of_their_class(world: World) -> None:
    probe_dx = {"vehicle_body": 1.8}  # the cabin stands on the body's centre
    for o in C.OBSTACLES:
        cx, cy = o.center_xy
        x = cx + probe_dx.get(o.name, 0.0)
        assert int(world.class_at(x, cy)) == o.cls, o.name
        half_y = o.size_m[1] / 2 if o.shape in ("box", "gable") else o.size_m[0]
        ground = float(world.height_at(cx, cy + half_y + 0.3))
        top = float(world.height_at(x, cy)) - ground
        # tops carry the obstacle's texture (vegetation 3 cm)
        assert top == pytest.approx(o.height_m + o.ridge_m, abs=0.1), o.name
    assert {o.cls for o in C.OBSTACLES} == {TerrainClass.HOUSE, TerrainClass.VEHICLE, TerrainClass.OBJECTS,
                                             TerrainClass.VEGETATION}


def test_the_person_walks_and_its_height_and_class_follow(world: World) -> None:
    (x0, y0), (x1, y1) = world.person_xy(0.0), world.person_xy(2.0)
    assert (x0, y0) == pytest.approx(C.WALKER.a)
    assert math.dist((x0, y0), (x1, y1)) == pytest.approx(2.0 * C.WALKER.speed_mps)
    assert int(world.class_at(x1, y1, t=2.0)) == TerrainClass.PERSON
    assert float(world.height_at(x1, y1, t=2.0)) == pytest.approx(C.WALKER.height_m, abs=0.02)
    assert int(world.class_at(x1, y1, t=0.0)) != TerrainClass.PERSON
    assert float(world.height_at(x1, y1, t=0.0)) < 0.1
    h, c = world.heightfield(2.0)
    ix, iy = world.geometry.index_of(np.array([x1, y1]))
    assert c[ix, iy] == TerrainClass.PERSON and h[ix, iy] == pytest.approx(C.WALKER.height_m, abs=0.02)
    win, mask, _ = world.person_footprint(2.0)
    g = world.geometry
    cx, cy = np.meshgrid(g.origin_xy_m[0] + np.arange(win[0].start, win[0].stop) * g.resolution_m,
                         g.origin_xy_m[1] + np.arange(win[1].start, win[1].stop) * g.resolution_m, indexing="ij")
    assert 300 < mask.sum() < 700  # pi * 0.25^2 / 0.02^2 = 491 cells
    assert np.array_equal(world.class_at(cx, cy, t=2.0), c[win])
    np.testing.assert_allclose(world.height_at(cx, cy, t=2.0), h[win], atol=1e-6)
    assert not np.any(world.terrain.class_id == TerrainClass.PERSON)  # the static course has no person


def test_the_scene_restamps_only_the_person(world: World) -> None:
    scene = world.scene()
    before = scene.field.height.copy()
    scene.set_time(3.0)
    scene.set_time(0.0)
    assert np.array_equal(scene.field.height, before)
    scene.set_time(3.0)
    changed = np.argwhere(scene.field.height != before)
    assert 0 < len(changed) < 2000
    px, py = world.person_xy(3.0)
    ix, iy = world.geometry.index_of(np.array([px, py]))
    assert scene.field.classes[ix + 1, iy + 1] == TerrainClass.PERSON


def test_lane_profiles_start_and_end_level(world: World) -> None:
    for lane in C.LANES:
        u0, z0, k, edge = profile_knots(lane)
        end = z0[-1] + k[-1] * lane.segments[-1].length_m + edge[-1]
        assert z0[0] == 0.0 and end == pytest.approx(0.0, abs=1e-12), lane.name
    # the south lane's start and the lawn well away from every lane sit at z = 0 (up to texture)
    assert abs(float(world.height_at(3.3, -4.25))) < 0.02
    assert abs(float(world.height_at(10.0, 2.0))) < 0.03


def test_outside_the_course_is_level_lawn(world: World) -> None:
    assert float(world.height_at(-5.0, 0.0)) == 0.0 and float(world.height_at(3.0, 9.0)) == 0.0
    assert int(world.class_at(25.0, 0.0)) == C.LAWN_CLASS


def test_the_same_seed_builds_the_same_world_and_another_seed_another() -> None:
    a, b, c = build_terrain(5), build_terrain(5), build_terrain(6)
    for name in ("height_m", "relief_m", "class_id", "albedo", "ride_m"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert not np.array_equal(a.height_m, c.height_m)
    assert a.patches == c.patches  # the layout is fixed; only the random texture and features change


def test_grid_covers_the_course_at_the_asked_resolution(world: World) -> None:
    g = world.geometry
    assert g.resolution_m == 0.02 and g.shape == (1000, 600)
    assert g.center_of(0, 0) == pytest.approx((0.01, -5.99))
    assert world.terrain.height_m.dtype == np.float32 and world.terrain.class_id.dtype == np.uint8
    assert int(world.terrain.class_id.max()) < 13
