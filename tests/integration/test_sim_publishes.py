"""The simulator end to end: an in-process Zenoh router on loopback, the sim as a client in a thread,
and a second client that checks every stream arrives, decodes and is geometrically consistent."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh

from common import keys
from common.geometry import check_rigid, transform_points
from common.messages import Image, Odometry, PointCloud, StereoPair, decode
from common.settings import ZenohSettings
from common.transport import open_session
from services.sim.rig import camera_mount, lidar_mount
from services.sim.service import run
from services.sim.settings import CameraParams, SimParams, SimSettings
from services.sim.world import default_world
from tests.conftest import free_port

REPO = Path(__file__).resolve().parents[2]
ROBOT = "robot"
CAMERAS = ("front", "right", "rear")


@pytest.fixture()
def router_endpoint() -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(ZenohSettings(mode="router", listen=[endpoint], connect=[],
                                        multicast_scouting=False, gossip=False))
    try:
        yield endpoint
    finally:
        router.close()


def client(endpoint: str) -> ZenohSettings:
    return ZenohSettings(mode="client", connect=[endpoint], multicast_scouting=False, gossip=False)


class Collector:
    """Payloads per key from a subscription, with a condition to wait on."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.payloads: dict[str, list[bytes]] = defaultdict(list)

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.payloads[str(sample.key_expr)].append(sample.payload.to_bytes())
            self.cond.notify_all()

    def counts(self) -> dict[str, int]:
        with self.cond:
            return {k: len(v) for k, v in self.payloads.items()}

    def wait_for(self, wanted: dict[str, int], timeout_s: float) -> bool:
        def ready() -> bool:
            return all(len(self.payloads.get(k, [])) >= n for k, n in wanted.items())

        with self.cond:
            return self.cond.wait_for(ready, timeout_s)


@dataclass
class Run:
    payloads: dict[str, list[bytes]]
    counts: dict[str, int]
    elapsed_s: float


def run_sim(endpoint: str, sim: SimParams, wanted: dict[str, int], timeout_s: float = 20.0) -> Run:
    """Run the simulator in a thread until ``wanted`` samples per key arrived; returns what arrived."""
    settings = SimSettings(robot=ROBOT, zenoh=client(endpoint), sim=sim)
    got = Collector()
    stop = threading.Event()
    result: dict[str, dict[str, int]] = {}
    with open_session(client(endpoint)) as listener:
        sub = listener.declare_subscriber(f"{keys.root(ROBOT)}/**", got)
        with open_session(settings.zenoh) as sim_session:
            worker = threading.Thread(target=lambda: result.update(counts=run(sim_session, settings, stop)))
            t_start = time.monotonic()
            worker.start()
            try:
                assert got.wait_for(wanted, timeout_s), got.counts()
            finally:
                stop.set()
                worker.join(timeout=10.0)
        elapsed = time.monotonic() - t_start
        sub.undeclare()
    assert not worker.is_alive()
    with got.cond:
        return Run({k: list(v) for k, v in got.payloads.items()}, result["counts"], elapsed)


def test_sim_publishes_decodable_consistent_streams(router_endpoint: str) -> None:
    k_odom, k_lidar = keys.odom(ROBOT), keys.lidar(ROBOT, "front")
    k_images = {c: keys.camera_image(ROBOT, c) for c in CAMERAS}
    r = run_sim(router_endpoint, SimParams(seed=0), {k_odom: 15, k_lidar: 15, **{k: 3 for k in k_images.values()}})
    assert set(r.payloads) == {k_odom, k_lidar, *k_images.values()}  # no stereo unless asked for

    odoms = [decode(p, Odometry) for p in r.payloads[k_odom]]
    clouds = [decode(p, PointCloud) for p in r.payloads[k_lidar]]
    # paced at 10 Hz and 3 Hz per camera: never faster (no bursts), not far slower even when loaded
    assert 0.4 * 10 * r.elapsed_s - 3 <= len(clouds) <= 10 * r.elapsed_s + 2
    for k in k_images.values():
        assert len(r.payloads[k]) <= SimParams().camera_rate_hz * r.elapsed_s + 2
    assert r.counts["published.lidar"] >= len(clouds)

    world = default_world(0)
    by_stamp = {o.stamp_ns: o for o in odoms}
    for o in odoms:
        check_rigid(o.T_odom_base, "T_odom_base")
        assert o.twist is not None and o.twist[0] == pytest.approx(0.5)
        assert o.cov is not None and o.cov.shape == (6, 6)
    for c in clouds:
        assert (c.kind, c.sensor, c.frame_id) == ("lidar", "front", "lidar_front")
        assert c.points.ndim == 2 and c.points.shape[1] == 3 and len(c.points) > 10000
        assert c.intensity is not None and len(c.intensity) == len(c.points)
        # the odometry of the same tick carries the same stamp, and the cloud's pose = base @ mount
        np.testing.assert_allclose(c.T_odom_sensor, by_stamp[c.stamp_ns].T_odom_base @ lidar_mount(), atol=1e-9)
        p = transform_points(c.T_odom_sensor, c.points).astype(np.float64)
        # low returns lie on the true surface within the range noise (and mm of drift), except those on
        # the walls of obstacles (vehicle, hedge, tree), whose cells hold the top
        low = p[:, 2] < 0.5
        dz = np.abs(p[low, 2] - world.height_at(p[low, 0], p[low, 1]))
        assert np.median(dz) < 0.02 and np.mean(dz < 0.1) > 0.75
    for cam, k in k_images.items():
        for im in (decode(b, Image) for b in r.payloads[k]):
            assert (im.camera, im.frame_id) == (cam, f"camera_{cam}")
            assert im.rgb.shape == (240, 320, 3) and im.depth is not None and im.depth.shape == (240, 320)
            check_rigid(im.T_odom_camera, "T_odom_camera")
            assert im.K[0, 0] == 200.0 and np.all(im.dist == 0.0)
            valid = np.isfinite(im.depth)
            assert valid.mean() > 0.3 and np.nanmax(im.depth) <= 10.0
            base = im.T_odom_camera @ np.linalg.inv(camera_mount(cam))
            assert base[2, 3] == pytest.approx(0.0, abs=0.05)  # the base rides on the ground
    stamps = [c.stamp_ns for c in clouds]
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time_ns()) < 30e9


def test_a_dropped_camera_is_silent_and_the_others_are_not(router_endpoint: str) -> None:
    sim = SimParams(drop=["camera_front@0s-1000s", "lidar@0-0.45"])
    k_right, k_rear = keys.camera_image(ROBOT, "right"), keys.camera_image(ROBOT, "rear")
    r = run_sim(router_endpoint, sim, {k_right: 3, k_rear: 3, keys.lidar(ROBOT, "front"): 3})
    assert keys.camera_image(ROBOT, "front") not in r.payloads
    assert r.counts["dropped.camera_front"] >= 3 and r.counts.get("published.camera_front", 0) == 0
    assert 1 <= r.counts["dropped.lidar"] <= 5  # ticks 0.0 .. 0.4 s (fewer if some were skipped)
    start = min(decode(p, Odometry).stamp_ns for p in r.payloads[keys.odom(ROBOT)])  # tick 0 is never skipped
    lidar_t = [(decode(p, PointCloud).stamp_ns - start) / 1e9 for p in r.payloads[keys.lidar(ROBOT, "front")]]
    assert min(lidar_t) == pytest.approx(0.5, abs=0.15) and min(lidar_t) > 0.45


def test_stereo_pairs_come_when_enabled_with_the_left_image(router_endpoint: str) -> None:
    sim = SimParams(camera=CameraParams(names=["front"], stereo=True))
    k_stereo, k_image = keys.camera_stereo(ROBOT, "front"), keys.camera_image(ROBOT, "front")
    r = run_sim(router_endpoint, sim, {k_stereo: 2, k_image: 2})
    images = {im.stamp_ns: im for im in (decode(p, Image) for p in r.payloads[k_image])}
    pairs = [decode(p, StereoPair) for p in r.payloads[k_stereo]]
    matched = [s for s in pairs if s.stamp_ns in images]
    assert matched
    for s in matched:
        assert s.baseline_m == pytest.approx(0.12) and s.left.shape == s.right.shape == (240, 320, 3)
        assert np.array_equal(s.left, images[s.stamp_ns].rgb)
        assert not np.array_equal(s.left, s.right)
        np.testing.assert_allclose(s.T_odom_camera, images[s.stamp_ns].T_odom_camera)


def test_cli_runs_until_sigterm_and_exits_cleanly(router_endpoint: str) -> None:
    env = {**os.environ, "TTA_ZENOH__CONNECT": json.dumps([router_endpoint]), "TTA_ROBOT": ROBOT,
           "TTA_SIM__CAMERA_RATE_HZ": "2"}
    got = Collector()
    with open_session(client(router_endpoint)) as listener:
        sub = listener.declare_subscriber(keys.odom(ROBOT), got)
        proc = subprocess.Popen([sys.executable, "-m", "services.sim", "--log-level", "warning",
                                 "--drop", "camera_rear@0s-5s"],
                                cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        try:
            assert got.wait_for({keys.odom(ROBOT): 2}, timeout_s=20.0), got.counts()
            proc.send_signal(signal.SIGTERM)
            out, _ = proc.communicate(timeout=10.0)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        sub.undeclare()
    assert proc.returncode == 0, out.decode(errors="replace")


def test_cli_refuses_a_bad_fault_before_joining_zenoh() -> None:
    out = subprocess.run([sys.executable, "-m", "services.sim", "--drop", "lidar@9s-3s"], cwd=REPO,
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 2
    assert "must end after it starts" in out.stderr
