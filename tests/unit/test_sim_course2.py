"""The second course (``blocks``): its own seeded layout, every feature at its nominal value on the true
heightfield, a lap past all of them, sensors that see the true surface, and the first course untouched."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.classes import TerrainClass
from common.geometry import transform_points
from services.sim.course import Rect
from services.sim.courses import blocks as B
from services.sim.courses.blocks_terrain import build_blocks_terrain
from services.sim.rig import Capture, Rig
from services.sim.route import Lap
from services.sim.settings import OdomParams, SimParams
from services.sim.terrain import build_terrain
from services.sim.world import World, default_world, make_world

QUIET = OdomParams(drift_xy_m_per_sqrt_m=0.0, drift_yaw_deg_per_sqrt_m=0.0)
LAYOUT = B.layout(0)
KERBS = [b.name for b in LAYOUT.blocks if b.kind == "kerb"]
SLOPES = [b.name for b in LAYOUT.blocks if b.kind == "slope"]


@pytest.fixture(scope="module")
def world() -> World:
    return make_world("blocks", 0)


def block(name: str) -> B.Block:
    return next(b for b in LAYOUT.blocks if b.name == name)


def lane_heights(world: World, b: B.Block, a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """True heights [m] at lane points (``a`` along the leg from the block's start, ``v`` to the left)."""
    x, y = LAYOUT.legs[b.leg].points(b.u0_m + a, v)
    return world.height_at(x, y)


def separation(r: Rect, q: Rect) -> float:
    """Distance [m] between two rectangles along x or y (negative: they overlap)."""
    return max(q.x0 - r.x1, r.x0 - q.x1, q.y0 - r.y1, r.y0 - q.y1)


def lap_points(lap: Lap, step_m: float = 0.02) -> np.ndarray:
    return np.array([lap.planar(s) for s in np.arange(0.0, lap.length_m, step_m)])


# --- layout and seeds --------------------------------------------------------------------------------

def test_seeds_give_different_layouts_and_the_same_seed_the_same_heights(world: World) -> None:
    where = {s: {b.name: (b.leg, b.u0_m) for b in B.layout(s).blocks} for s in range(20)}
    fixed = KERBS + SLOPES + ["tall_grass"]  # (the stairs' and holes' names carry their random sizes)
    for s in range(1, 20):  # most features move between seeds
        assert sum(where[s][n] != where[0][n] for n in fixed) >= 11
    again = build_blocks_terrain(0)
    assert again.height_m.tobytes() == world.terrain.height_m.tobytes()
    assert again.class_id.tobytes() == world.terrain.class_id.tobytes()
    other = make_world("blocks", 1)
    assert float(np.abs(other.terrain.height_m - world.terrain.height_m).max()) > 0.2


def test_its_seed_stream_is_not_the_first_courses() -> None:
    ours = {tuple(g.random(3)) for s in range(10) for g in B.streams(s)}
    theirs = {tuple(g.random(3)) for s in range(10) for seq in ([s, 1], [2, s], [s])
              for g in [np.random.default_rng(c) for c in np.random.SeedSequence(seq).spawn(3)]
              + [np.random.default_rng(seq)]}
    assert len(ours) == 40 and not ours & theirs


@pytest.mark.parametrize("seed", range(0, 200, 7))
def test_every_seed_places_all_required_features_apart_on_the_course(seed: int) -> None:
    lay = B.layout(seed)
    names = {b.name for b in lay.blocks}
    assert {f"kerb_{cm}cm_{deg}deg" for cm in (5, 10, 15, 20, 25) for deg in (0, 45)} <= names
    assert {"slope_10deg", "slope_20deg", "slope_30deg", "tall_grass"} <= names
    (stairs,) = [b for b in lay.blocks if b.kind == "stairs"]
    assert 2 <= stairs.n_steps <= 4 and 0.15 <= stairs.step_m <= 0.20
    holes = [b for b in lay.blocks if b.kind == "hole"]
    assert len(holes) == 2 and all(0.2 <= h.step_m <= 0.4 and 0.5 <= min(h.length_m, h.width_m)
                                   and max(h.length_m, h.width_m) <= 1.0 for h in holes)
    for s in (b for b in lay.blocks if b.kind == "slope"):
        assert s.length_m >= 3.0 and s.width_m >= 2.0
    x0, y0, x1, y1 = B.EXTENT
    feet = [lay.legs[b.leg].rect(*b.footprint()) for b in lay.blocks]
    patches = [lay.patch(b).rect for b in lay.blocks]
    for i, r in enumerate(feet):
        assert x0 <= r.x0 and r.x1 <= x1 and y0 <= r.y0 and r.y1 <= y1
        for j, q in enumerate(feet):  # flat ground between any two features, and no patch on another one
            if j != i:
                assert separation(r, q) >= B.GAP_M - 1e-6 and separation(patches[i], q) > 0.2


# --- nominal values on the true heightfield ------------------------------------------------------------

@pytest.mark.parametrize("name", SLOPES)
def test_a_slopes_fitted_plane_reads_its_nominal_angle_rising_away_from_the_route(world: World, name: str) -> None:
    p = LAYOUT.patch(block(name))
    g = world.geometry
    x, y = g.cell_centers()
    inside = (x >= p.rect.x0) & (x < p.rect.x1) & (y >= p.rect.y0) & (y < p.rect.y1)
    A = np.stack([x[inside], y[inside], np.ones(int(inside.sum()))], axis=1)
    c, *_ = np.linalg.lstsq(A, world.terrain.height_m[inside].astype(np.float64), rcond=None)
    assert math.degrees(math.atan(math.hypot(c[0], c[1]))) == pytest.approx(p.slope_deg, abs=0.5)
    leg = LAYOUT.legs[block(name).leg]
    assert c[0] * -leg.axis[1] + c[1] * leg.axis[0] > 0  # uphill = to the left of the leg (the infield)
    assert min(p.rect.size) >= 2.0 and max(p.rect.size) >= 3.0


@pytest.mark.parametrize("name", KERBS)
def test_a_kerbs_height_across_its_edge_is_nominal_at_its_angle(world: World, name: str) -> None:
    b = block(name)
    v = np.linspace(-0.7, 0.7, 71)
    edge = b.edge_a(v)
    rise = lane_heights(world, b, edge + 0.15, v) - lane_heights(world, b, edge - 0.15, v)
    assert float(np.median(rise)) == pytest.approx(b.step_m, abs=0.005)
    # where the height crosses half the step along the leg, at each v: the edge's angle to the perpendicular
    a = np.arange(-0.95, b.length_m - 0.05, 0.005)  # (the next feature is at least GAP_M away)
    h = lane_heights(world, b, a[None, :], v[:, None])
    found = a[np.argmax(h > b.step_m / 2, axis=1)]
    tilt = np.polyfit(v, found, 1)[0]
    assert math.degrees(math.atan(abs(tilt))) == pytest.approx(b.angle_deg, abs=1.0)


def test_the_staircase_has_equal_risers_and_treads(world: World) -> None:
    (b,) = [b for b in LAYOUT.blocks if b.kind == "stairs"]
    v = np.linspace(-0.7, 0.7, 29)
    for k in range(b.n_steps):
        u = k * B.TREAD_M
        rise = lane_heights(world, b, np.full_like(v, u + 0.1), v) - lane_heights(world, b, np.full_like(v, u - 0.1), v)
        assert float(np.median(rise)) == pytest.approx(b.step_m, abs=0.005)
    a = np.arange(-0.5, (b.n_steps - 1) * B.TREAD_M + 0.5, 0.005)
    h = np.median(lane_heights(world, b, a[None, :], v[:, None]), axis=0)
    edges = [a[np.argmax(h > (k + 0.5) * b.step_m)] for k in range(b.n_steps)]
    assert np.diff(edges) == pytest.approx(B.TREAD_M, abs=0.025)


def test_holes_read_their_depth_and_size(world: World) -> None:
    for b in (b for b in LAYOUT.blocks if b.kind == "hole"):
        r = LAYOUT.patch(b).rect
        xs, ys = np.meshgrid(np.linspace(r.x0 + 0.05, r.x1 - 0.05, 20), np.linspace(r.y0 + 0.05, r.y1 - 0.05, 20))
        ring = np.linspace(0, 2 * math.pi, 200, endpoint=False)
        cx, cy = r.center
        rad = 0.15 + math.hypot(*r.size) / 2
        depth = float(np.median(world.height_at(cx + rad * np.cos(ring), cy + rad * np.sin(ring)))
                      - np.median(world.height_at(xs, ys)))
        assert depth == pytest.approx(b.step_m, abs=0.005)
        assert 0.5 <= min(r.size) and max(r.size) <= 1.0
        assert int(world.class_at(cx, cy)) == TerrainClass.MUD


def test_tall_grass_is_vegetation_with_a_small_height_texture(world: World) -> None:
    p = LAYOUT.patch(block("tall_grass"))
    g = world.geometry
    x, y = g.cell_centers()
    inside = (x >= p.rect.x0) & (x < p.rect.x1) & (y >= p.rect.y0) & (y < p.rect.y1)
    h, rel = world.terrain.height_m[inside], world.terrain.relief_m[inside]
    tufts = rel > p.step_m / 2
    assert np.all(world.terrain.class_id[inside] == TerrainClass.VEGETATION)
    assert float(h[tufts].mean() - h[~tufts].mean()) == pytest.approx(p.step_m, abs=0.001)
    assert float(h[~tufts].std()) == pytest.approx(p.roughness_m, rel=0.02)
    assert 0.25 <= tufts.mean() <= 0.35 and float(np.abs(h).max()) < 0.2


# --- the lap -----------------------------------------------------------------------------------------

def test_the_lap_is_closed_stays_on_the_course_and_passes_every_feature(world: World) -> None:
    lap = world.lap
    pts = lap_points(lap)
    assert lap.planar(lap.length_m) == pytest.approx(lap.planar(0.0))
    assert np.allclose(np.hypot(*np.diff(pts[:, :2], axis=0).T), 0.02, atol=1e-4)
    x0, y0, x1, y1 = B.EXTENT
    assert pts[:, 0].min() >= x0 + 1.5 and pts[:, 0].max() <= x1 - 1.5
    assert pts[:, 1].min() >= y0 + 1.5 and pts[:, 1].max() <= y1 - 1.5
    for b in LAYOUT.blocks:
        r = LAYOUT.patch(b).rect
        dist = np.maximum(np.maximum(r.x0 - pts[:, 0], pts[:, 0] - r.x1),
                          np.maximum(r.y0 - pts[:, 1], pts[:, 1] - r.y1))
        if b.kind in ("kerb", "stairs", "grass"):  # driven over, along the leg (so edges are met at their angle)
            on = dist < 0
            leg = LAYOUT.legs[b.leg]
            assert on.any(), b.name
            assert np.allclose(np.cos(pts[on, 2]) * leg.axis[0] + np.sin(pts[on, 2]) * leg.axis[1], 1.0)
        else:  # beside it, within reach of the sensors, clear of the vehicle's footprint
            assert 0.5 <= dist.min() <= 1.6, b.name
    assert float(world.height_at(pts[:, 0], pts[:, 1]).max()) < 4 * 0.2 + 0.05  # the top of the stairs


def test_a_rig_on_the_blocks_course_starts_on_its_lap_and_rides_the_kerbs() -> None:
    rig = Rig(SimParams(course="blocks", seed=0, odom=QUIET))
    assert rig.world is make_world("blocks", 0) and rig.vehicle.lap is rig.world.lap
    assert rig.true_base(0.0)[:3, 3] == pytest.approx((4.0, -6.0, 0.0), abs=0.02)
    b = block("kerb_25cm_0deg")
    t_top = (LAYOUT.legs[b.leg].s0_m + b.u0_m + b.length_m / 2) / rig.params.speed_mps
    assert rig.true_base(t_top)[2, 3] == pytest.approx(0.25, abs=0.02)
    with pytest.raises(ValueError):
        SimParams(sensor_height_m=0.4)
    with pytest.raises(ValueError):
        SimParams(course="hills")  # type: ignore[arg-type]


@pytest.mark.parametrize("height_m", [0.5, 1.5])
def test_the_lidar_on_the_blocks_course_sees_the_true_surface(height_m: float) -> None:
    b = block("slope_30deg")
    leg = LAYOUT.legs[b.leg]
    rig = Rig(SimParams(course="blocks", seed=0, odom=QUIET, sensor_height_m=height_m,
                        start_s_m=leg.s0_m + b.u0_m - 1.0))
    assert rig.T_base_lidar[2, 3] == height_m
    c = Capture(0.0, 0)
    cloud = rig.cloud(c)
    p = transform_points(rig.true_base(0.0) @ rig.T_base_lidar, cloud.points.astype(np.float64))
    err = np.abs(p[:, 2] - rig.world.height_at(p[:, 0], p[:, 1]))
    assert len(p) > 10_000 and float(np.median(err)) < 0.02
    r = LAYOUT.patch(b).rect
    face = (p[:, 0] >= r.x0) & (p[:, 0] < r.x1) & (p[:, 1] >= r.y0) & (p[:, 1] < r.y1)
    assert face.sum() > 300 and float(np.median(err[face])) < 0.03
    frame = rig.frame("front", c)  # the cameras' depth lies on the same surface
    ok = np.isfinite(frame.depth)
    v, u = np.nonzero(ok)
    K = rig.camera.K
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(len(u))], axis=1)
    q = transform_points(rig.true_base(0.0) @ rig.T_base_camera["front"], rays * frame.depth[ok][:, None])
    assert ok.mean() > 0.5 and float(np.median(np.abs(q[:, 2] - rig.world.height_at(q[:, 0], q[:, 1])))) < 0.02


# --- the first course stays the default ------------------------------------------------------------------

def test_the_default_course_is_unchanged() -> None:
    assert make_world("lanes", 0) is default_world(0, 0.02)
    w = make_world("lanes", 0)
    x, y = np.meshgrid(np.arange(-1.0, 21.0, 0.173), np.arange(-7.0, 7.0, 0.131), indexing="ij")
    assert w.height_at(x, y).tobytes() == World(build_terrain(0)).height_at(x, y).tobytes()
    rig = Rig(SimParams(seed=0))
    assert rig.world is default_world(0, 0.02) and rig.params.lidar_height_m == 0.8
    assert rig.T_base_lidar[2, 3] == 0.8
    assert lap_points(rig.vehicle.lap, 0.37).tobytes() == lap_points(Lap(), 0.37).tobytes()
    assert rig.vehicle.lap.length_m == pytest.approx(47.42, abs=0.01)
