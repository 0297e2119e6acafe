"""The simulator end to end: an in-process Zenoh router on loopback, the sim as a client in a thread,
and a second client that checks every stream arrives, decodes and is geometrically consistent."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from common import keys
from common.geometry import check_rigid, transform_points
from common.messages import Image, Odometry, PointCloud, decode
from common.settings import ZenohSettings
from common.transport import open_session
from services.sim.service import SimParams, SimSettings, run
from services.sim.world import camera_mount, lidar_mount

REPO = Path(__file__).resolve().parents[2]
ROBOT = "robot"
RUN_S = 1.5


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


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

    def wait_for(self, wanted: set[str], min_each: int, timeout_s: float) -> bool:
        def ready() -> bool:
            return all(len(self.payloads.get(k, [])) >= min_each for k in wanted)

        with self.cond:
            return self.cond.wait_for(ready, timeout_s)


def test_sim_publishes_decodable_consistent_streams(router_endpoint: str) -> None:
    k_odom, k_lidar = keys.odom(ROBOT), keys.lidar(ROBOT, "front")
    k_image = keys.camera_image(ROBOT, "front")
    settings = SimSettings(robot=ROBOT, zenoh=client(router_endpoint), sim=SimParams(seed=0))
    got = Collector()
    stop = threading.Event()
    result: dict[str, dict[str, int]] = {}
    with open_session(client(router_endpoint)) as listener:
        sub = listener.declare_subscriber(f"{keys.root(ROBOT)}/**", got)
        with open_session(settings.zenoh) as sim_session:
            worker = threading.Thread(target=lambda: result.update(counts=run(sim_session, settings, stop)))
            t_start = time.monotonic()
            worker.start()
            try:
                # about RUN_S at 10 Hz; the image stream (5 Hz) is then well past its first frames
                n_fast = round(RUN_S * 10)
                assert got.wait_for({k_odom, k_lidar}, min_each=n_fast, timeout_s=15.0), got.counts()
                assert got.wait_for({k_image}, min_each=3, timeout_s=5.0), got.counts()
            finally:
                stop.set()
                worker.join(timeout=10.0)
        elapsed = time.monotonic() - t_start
        sub.undeclare()
    assert not worker.is_alive()
    with got.cond:
        payloads = {k: list(v) for k, v in got.payloads.items()}
    assert set(payloads) == {k_odom, k_lidar, k_image}

    odoms = [decode(p, Odometry) for p in payloads[k_odom]]
    clouds = [decode(p, PointCloud) for p in payloads[k_lidar]]
    images = [decode(p, Image) for p in payloads[k_image]]
    # 10 Hz and 5 Hz, with slack for a loaded machine and the start-up
    # paced at 10 Hz and 5 Hz: never faster (no bursts), and not far slower even on a loaded machine
    assert 0.5 * 10 * elapsed - 2 <= len(clouds) <= 10 * elapsed + 2
    assert 0.5 * 5 * elapsed - 2 <= len(images) <= 5 * elapsed + 2
    assert result["counts"]["published.lidar"] >= len(clouds)

    by_stamp = {o.stamp_ns: o for o in odoms}
    for o in odoms:
        check_rigid(o.T_odom_base, "T_odom_base")
        assert o.twist is not None and o.twist.shape == (6,)
    for c in clouds:
        assert (c.kind, c.sensor, c.frame_id) == ("lidar", "front", "lidar_front")
        assert c.points.ndim == 2 and c.points.shape[1] == 3 and len(c.points) > 5000
        check_rigid(c.T_odom_sensor, "T_odom_sensor")
        # the odometry of the same tick carries the same stamp, and the cloud's pose = base @ mount
        T_base = by_stamp[c.stamp_ns].T_odom_base
        np.testing.assert_allclose(c.T_odom_sensor, T_base @ lidar_mount(), atol=1e-9)
        z = transform_points(c.T_odom_sensor, c.points)[:, 2]
        assert z.min() > -0.2 and np.mean(np.abs(z) < 0.1) > 0.8  # mostly ground at z = 0
    for im in images:
        assert (im.camera, im.frame_id) == ("front", "camera_front")
        assert im.rgb.shape == (240, 320, 3) and im.depth is not None and im.depth.shape == (240, 320)
        check_rigid(im.T_odom_camera, "T_odom_camera")
        assert im.T_odom_camera[2, 3] == pytest.approx(camera_mount()[2, 3])
        assert im.K[0, 0] == 200.0 and np.all(im.dist == 0.0)
        valid = np.isfinite(im.depth)
        assert valid.mean() > 0.3 and np.nanmax(im.depth) <= 10.0
    stamps = [c.stamp_ns for c in clouds]
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time_ns()) < 30e9


def test_cli_runs_until_sigterm_and_exits_cleanly(router_endpoint: str) -> None:
    env = {**os.environ, "TTA_ZENOH__CONNECT": json.dumps([router_endpoint]), "TTA_ROBOT": ROBOT,
           "TTA_SIM__CAMERA_RATE_HZ": "2"}
    got = Collector()
    with open_session(client(router_endpoint)) as listener:
        sub = listener.declare_subscriber(keys.odom(ROBOT), got)
        proc = subprocess.Popen([sys.executable, "-m", "services.sim", "--log-level", "warning"],
                                cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        try:
            assert got.wait_for({keys.odom(ROBOT)}, min_each=2, timeout_s=20.0), got.counts()
            proc.send_signal(signal.SIGTERM)
            out, _ = proc.communicate(timeout=10.0)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        sub.undeclare()
    assert proc.returncode == 0, out.decode(errors="replace")
