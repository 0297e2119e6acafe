"""The simulated vehicle: its lap, riding on the terrain, odometry drift, faults, pacing, determinism."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from common.errors import ConfigError
from common.geometry import check_rigid
from common.messages import encode
from services.sim import course as C
from services.sim.faults import Faults, parse_fault, stream_names
from services.sim.odometry import Drift
from services.sim.rig import Capture, Rig, camera_mount, lidar_mount
from services.sim.route import Lap
from services.sim.service import Ticker, _jobs
from services.sim.settings import CameraParams, OdomParams, SimParams
from services.sim.world import default_world
from tools.bench.sim import main as bench_main

QUIET = OdomParams(drift_xy_m_per_sqrt_m=0.0, drift_yaw_deg_per_sqrt_m=0.0)


@pytest.fixture(scope="module")
def rig() -> Rig:
    return Rig(SimParams(seed=0))


# --- route ------------------------------------------------------------------------------------------

def test_the_lap_is_closed_smooth_and_as_long_as_its_pieces() -> None:
    lap = Lap()
    r = C.ROUTE_CORNER_RADIUS_M
    x0, y0, x1, y1 = C.ROUTE_RECT
    assert lap.length_m == pytest.approx(2 * (x1 - x0 - 2 * r) + 2 * (y1 - y0 - 2 * r) + 2 * math.pi * r)
    s = np.arange(0.0, lap.length_m, 0.01)
    p = np.array([lap.planar(v) for v in s])
    steps = np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1]))
    assert np.allclose(steps, 0.01, atol=1e-4)  # unit speed, no jumps
    assert lap.planar(lap.length_m + 1.0) == pytest.approx(lap.planar(1.0))
    assert p[0] == pytest.approx((x0 + r, y0, 0.0))


def test_the_lap_crosses_every_lane_patch_and_meets_edges_head_on(rig: Rig) -> None:
    lap = rig.vehicle.lap
    pts = np.array([lap.planar(v) for v in np.arange(0.0, lap.length_m, 0.02)])
    for p in rig.world.patches():
        if p.feature == "hole":
            continue
        inside = ((pts[:, 0] >= p.rect.x0) & (pts[:, 0] < p.rect.x1) & (pts[:, 1] >= p.rect.y0)
                  & (pts[:, 1] < p.rect.y1))
        assert inside.any(), p.name
        if p.feature == "edge":  # driven -x along the north lane, across the edge line
            assert np.allclose(np.cos(pts[inside, 2]), -1.0)
    # and keeps clear of the hole and the obstacles
    hole = C.HOLE.rect
    dist = np.maximum(np.maximum(hole.x0 - pts[:, 0], pts[:, 0] - hole.x1),
                      np.maximum(hole.y0 - pts[:, 1], pts[:, 1] - hole.y1))
    assert dist.min() > 0.6
    ground = rig.world.terrain.relief_m
    assert float(np.max(rig.world.height_at(pts[:, 0], pts[:, 1]))) < 0.45  # no obstacle on the route
    assert ground.max() > 2.0  # (there are obstacles)


def test_the_vehicle_moves_at_its_speed_and_rides_on_the_terrain(rig: Rig) -> None:
    v = rig.vehicle
    poses = [v.pose_at(t) for t in np.arange(0.0, 20.0, 0.5)]
    for T in poses:
        check_rigid(T, "pose")
    assert v.pose_at(0.0)[:3, 3] == pytest.approx((3.25, -4.25, 0.0), abs=0.01)
    xy = np.array([T[:2, 3] for T in poses])
    assert np.allclose(np.hypot(*np.diff(xy, axis=0).T), 0.5 * 0.5, atol=1e-3)
    # on the 12 deg hill of the east leg the base pitches up and rides at the surface's height
    t_hill = (C.SOUTH.segments[-1].length_m + sum(s.length_m for s in C.SOUTH.segments[:-1])
              + math.pi / 2 * 1.5 + 1.25 + 0.75) / 0.5
    T = v.pose_at(t_hill)
    pitch = math.degrees(math.asin(T[2, 0]))
    assert pitch == pytest.approx(12.0, abs=1.0)
    assert T[2, 3] == pytest.approx(float(rig.world.height_at(T[0, 3], T[1, 3])), abs=0.03)


def test_twist_is_speed_and_yaw_rate(rig: Rig) -> None:
    assert rig.vehicle.twist_at(1.0) == pytest.approx([0.5, 0, 0, 0, 0, 0])
    t_arc = (13.5 + 1.0) / 0.5
    assert rig.vehicle.twist_at(t_arc)[5] == pytest.approx(0.5 / C.ROUTE_CORNER_RADIUS_M)


# --- odometry ---------------------------------------------------------------------------------------

def test_odometry_without_drift_is_the_true_pose() -> None:
    rig = Rig(SimParams(odom=QUIET))
    for t in (0.0, 33.3, 150.0):
        assert rig.odom_base(t) == pytest.approx(rig.true_base(t), abs=1e-9)


def test_drift_starts_at_zero_grows_like_a_random_walk_and_is_seeded() -> None:
    lap = Lap()
    errors = []
    for seed in range(40):
        d = Drift(lap.planar, seed, 0.01, 0.0, step_m=0.05)
        assert d.correction(0.0) == pytest.approx(np.eye(4))
        errors.append(d.correction(100.0)[:2, 3])
    # x and y each walk with 0.01 m / sqrt(m): after 100 m, 0.1 m per axis
    assert np.std(np.array(errors)) == pytest.approx(0.1, rel=0.25)
    a, b = Drift(lap.planar, 3, 0.01, 0.001), Drift(lap.planar, 3, 0.01, 0.001)
    b.correction(80.0)  # computing further first does not change earlier values
    assert np.array_equal(a.correction(40.0), b.correction(40.0))


def test_published_covariance_grows_with_distance(rig: Rig) -> None:
    covs = [rig.drift.covariance(s) for s in (0.0, 10.0, 50.0, 200.0)]
    var_xy = [c[0, 0] + c[1, 1] for c in covs]
    var_yaw = [c[5, 5] for c in covs]
    assert var_xy[0] == 0.0 and all(a < b for a, b in zip(var_xy, var_xy[1:], strict=False))
    assert all(a < b for a, b in zip(var_yaw, var_yaw[1:], strict=False))
    sigma = rig.params.odom.drift_xy_m_per_sqrt_m
    assert covs[1][0, 0] >= sigma**2 * 10.0 * 0.99  # at least the plain random walk
    for c in covs:
        assert np.allclose(c, c.T) and np.all(np.linalg.eigvalsh(c) >= -1e-12)


def test_messages_carry_the_drifting_pose_and_sensors_the_true_view(rig: Rig) -> None:
    c = Capture(60.0, 1_000_000_000)
    odom = rig.odometry(c)
    assert odom.T_odom_base == pytest.approx(rig.odom_base(60.0))
    assert not np.allclose(odom.T_odom_base, rig.true_base(60.0), atol=1e-4)  # drift after 30 m
    assert odom.cov is not None and odom.cov[0, 0] > 0
    cloud = rig.cloud(c)
    assert cloud.T_odom_sensor == pytest.approx(odom.T_odom_base @ lidar_mount())
    image = rig.image("right", c)
    assert image.T_odom_camera == pytest.approx(odom.T_odom_base @ camera_mount("right"))


def test_depth_does_not_depend_on_the_image_style() -> None:
    c = Capture(30.0, 0)
    photo, flat = (Rig(SimParams(camera={"style": s})).frame("front", c) for s in ("photometric", "flat"))
    assert not np.array_equal(photo.rgb, flat.rgb) and np.isfinite(flat.depth).mean() > 0.5
    np.testing.assert_array_equal(photo.depth, flat.depth)


def test_semi_global_matching_recovers_the_disparity_of_a_stereo_pair() -> None:
    """On the flat style's texture (on photometric pairs the matcher is weaker: docs/accuracy.md)."""
    rig = Rig(SimParams(camera={"style": "flat"}))
    c = Capture(30.0, 0)
    pair = rig.stereo("front", c)
    assert pair.baseline_m == 0.12 and pair.left.shape == pair.right.shape == (240, 320, 3)
    assert np.array_equal(pair.left, rig.frame("front", c).rgb)
    gray = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in (pair.left, pair.right)]
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=64, blockSize=7, P1=8 * 49, P2=32 * 49,
                                 uniquenessRatio=5, speckleWindowSize=50, speckleRange=2)
    disparity = sgbm.compute(*gray).astype(np.float32) / 16.0
    depth = Rig(SimParams(camera=CameraParams(disparity_sigma_px=0.0))).frame("front", c).depth
    expected = rig.camera.focal_px * pair.baseline_m / depth
    ok = (disparity > 0) & np.isfinite(expected)
    assert ok.mean() > 0.4
    assert np.mean(np.abs(disparity[ok] - expected[ok]) < 1.0) > 0.7


# --- faults and pacing -------------------------------------------------------------------------------

def test_fault_specs_parse_and_bad_ones_are_refused() -> None:
    assert parse_fault("lidar@20s-35s").covers("lidar", 20.0)
    f = parse_fault("camera_front@5-9.5")
    assert (f.stream, f.t0_s, f.t1_s) == ("camera_front", 5.0, 9.5)
    assert not f.covers("camera_front", 9.5) and not f.covers("lidar", 6.0)
    for bad in ("lidar", "lidar@20s", "lidar@35s-20s", "@1-2", "lidar@a-b"):
        with pytest.raises(ConfigError):
            parse_fault(bad)
    with pytest.raises(ConfigError, match="unknown stream"):
        Faults(["camera_left@1-2"], stream_names(["front"]))
    with pytest.raises(ValueError, match="unknown stream"):
        SimParams(drop=["lidr@1-2"])


class FakePubs:
    """Stands in for the publishers: records (stream, stamp) of every put, applies the faults."""

    def __init__(self, p: SimParams) -> None:
        self.faults = p.faults()
        self.put_log: list[tuple[str, int]] = []

    def wanted(self, stream: str, t_s: float) -> bool:
        return not self.faults.active(stream, t_s)

    def put(self, stream: str, msg: object) -> None:
        self.put_log.append((stream, msg.stamp_ns))  # type: ignore[attr-defined]


def test_faults_silence_the_right_stream_in_the_right_window() -> None:
    p = SimParams(drop=["lidar@0.5s-1.0s", "camera_front@0.2-0.6"], camera_rate_hz=5.0,
                  camera=CameraParams(names=["front", "rear"]))
    rig = Rig(p)
    pubs = FakePubs(p)
    jobs = {j.name: j for j in _jobs(rig, pubs, p, 0.0)}  # type: ignore[arg-type]
    for job in jobs.values():
        for k in range(15):  # 1.5 s of LiDAR ticks, 7.5 s of camera ticks
            t = job.ticker.t0 + k * job.ticker.period_s
            job.produce(Capture(t, int(round(t * 1e9))))
    got: dict[str, list[float]] = {}
    for stream, stamp in pubs.put_log:
        got.setdefault(stream, []).append(stamp / 1e9)
    lidar_t = np.round(got["lidar"], 3).tolist()
    assert lidar_t == [0.0, 0.1, 0.2, 0.3, 0.4, 1.0, 1.1, 1.2, 1.3, 1.4]  # 0.5..0.9 dropped
    assert len(got["odom"]) == 15  # odometry untouched
    assert np.round(got["camera_front"], 3).tolist() == [0.0, *np.round(np.arange(0.6, 2.9, 0.2), 3).tolist()]
    assert len(got["camera_rear"]) == 15 and got["camera_rear"][0] == pytest.approx(0.1)  # staggered


def test_ticker_keeps_a_fixed_grid_and_skips_after_overruns() -> None:
    tick = Ticker(0.1, t0=100.0)
    assert tick.due(100.0) and tick.advance(100.02) == 0 and tick.next_s == pytest.approx(100.1)
    assert not tick.due(100.09)
    assert tick.advance(100.13) == 0 and tick.next_s == pytest.approx(100.2)  # late start, no drift
    assert tick.advance(100.45) == 2 and tick.next_s == pytest.approx(100.5)  # overran: skip, no burst
    assert tick.skipped == 2


def test_the_bench_times_every_stage(capsys: pytest.CaptureFixture[str]) -> None:
    assert bench_main(["--frames", "2", "--cpu-seconds", "0"]) == 0
    out = capsys.readouterr().out
    for stage in ("lidar_scan", "camera_frame", "image_message_encoded", "stereo_pair_encoded"):
        assert stage in out
    assert all(float(line.split()[2]) > 0 for line in out.splitlines())


# --- determinism --------------------------------------------------------------------------------------

def test_the_same_seed_gives_identical_bytes_for_the_same_time() -> None:
    p = SimParams(seed=4, camera=CameraParams(stereo=True))

    def payloads(rig: Rig, t: float) -> list[bytes]:
        c = Capture(t, 1_700_000_000_000_000_000 + int(t * 1e9))
        return [encode(m) for m in (rig.odometry(c), rig.cloud(c), rig.image("front", c), rig.image("rear", c),
                                    rig.stereo("right", c))]

    a, b = Rig(p), Rig(p, default_world(4))
    b.cloud(Capture(3.0, 0))  # a different history (another instant rendered first) changes nothing
    first, second = payloads(a, 12.5), payloads(b, 12.5)
    assert first == second
    other = payloads(Rig(SimParams(seed=5)), 12.5)
    assert all(x != y for x, y in zip(first[1:4], other[1:4], strict=True))
