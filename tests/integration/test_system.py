"""The whole system as a user runs it: ``tta up`` in a subprocess, checked from the outside."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest
import zenoh

from common import keys
from common.gridmap import geometry_of
from common.messages import GridMap, PointCloud, decode, encode
from common.settings import ZenohSettings
from common.transport import MSGPACK, get_bytes, open_session
from tests.conftest import REPO, free_port, wait_for
from tools.launch import free_ports

pytestmark = pytest.mark.slow
CONTRACT_CHECK = REPO.parent / "shared" / "tools" / "contract_check.py"


@dataclass
class Running:
    proc: subprocess.Popen[bytes]
    api: str
    router: str
    log: Path

    def children(self) -> dict[str, int]:
        """pid of each supervised child, by the module it runs."""
        out = {}
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
                cmd = (stat.parent / "cmdline").read_bytes().split(b"\0")
            except (OSError, IndexError, ValueError):
                continue
            if ppid == self.proc.pid and len(cmd) > 2:
                out[cmd[2].decode().rsplit(".", 1)[-1]] = int(stat.parent.name)
        return out


def start(tmp: Path, *args: str) -> Running:
    """``./dev up`` (the README's first command) on free ports; the test run has installed .venv."""
    router_port = free_port()
    api_port = free_ports(3, avoid=(router_port,))  # API, mapper and segmenter health on three in a row
    env = {**os.environ, "TTA_API_TOKEN": "system-test", "PYTHONUNBUFFERED": "1"}
    router = f"tcp/127.0.0.1:{router_port}"
    proc = subprocess.Popen([str(REPO / "dev"), "up", "--api", f"127.0.0.1:{api_port}",
                             "--router", router, "--state-dir", str(tmp), *args],
                            cwd=REPO, env=env, stdout=open(tmp / "up.log", "wb"), stderr=subprocess.STDOUT)
    return Running(proc, f"http://127.0.0.1:{api_port}", router, tmp / "up.log")


def stop(r: Running) -> int:
    r.proc.send_signal(signal.SIGTERM)
    return r.proc.wait(timeout=20)


@pytest.fixture
def system(tmp_path: Path) -> Iterator[Running]:
    r = start(tmp_path)
    yield r
    if r.proc.poll() is None:
        stop(r)


@pytest.fixture
def system_no_sim(tmp_path: Path) -> Iterator[Running]:
    r = start(tmp_path, "--no-sim")
    yield r
    if r.proc.poll() is None:
        stop(r)


def get_json(url: str) -> dict | None:
    try:
        r = httpx.get(url, timeout=2.0)
        return r.json() if r.status_code == 200 else None
    except httpx.HTTPError:
        return None


def all_ok(api: str) -> bool:
    h = get_json(api + "/health")
    return bool(h) and all(h["services"].get(s, {}).get("status") == "ok" for s in ("segmenter", "mapper", "fuser"))


def test_up_serves_a_fused_map_and_every_service_is_ok(system: Running) -> None:
    wait_for(lambda: all_ok(system.api), 45.0, 0.5, "segmenter, mapper and fuser ok")
    r = httpx.get(system.api + "/maps/fused", params={"format": "msgpack"}, timeout=5.0)
    m = decode(r.content, GridMap)
    assert np.isfinite(m.layers["t_fused"]).sum() > 1000
    assert np.isfinite(m.layers["t_appearance"]).any()  # the camera's classes reached the map
    children = system.children()
    assert set(children) == {"cli", "fuser", "mapper", "segmenter", "sim"}
    assert stop(system) == 0
    assert not any(Path(f"/proc/{pid}").exists() and b"zombie" not in Path(f"/proc/{pid}/status").read_bytes()
                   for pid in children.values())


def test_a_crashed_service_is_restarted(system: Running) -> None:
    wait_for(lambda: all_ok(system.api), 45.0, 0.5, "all ok")
    old = system.children()["mapper"]
    os.kill(old, signal.SIGKILL)
    wait_for(lambda: system.children().get("mapper") not in (None, old), 10.0, 0.2, "a new mapper process")
    wait_for(lambda: all_ok(system.api), 30.0, 0.5, "the mapper ok again")


def elevation_at(s: zenoh.Session, z: float, put: bool = True) -> float | None:
    """Put a flat patch at height ``z`` (1-2 m, 1-2 m from the origin) and read the mapped height at its
    centre (None while unknown)."""
    if put:
        rng = np.random.default_rng(1)
        pts = np.c_[rng.uniform(1.0, 2.0, (5000, 2)), np.full(5000, z)].astype(np.float32)
        msg = PointCloud(stamp_ns=time.time_ns(), frame_id="odom", sensor="front", kind="lidar", points=pts,
                         T_odom_sensor=np.eye(4))
        s.put(keys.lidar("robot", "front"), encode(msg), encoding=MSGPACK)
    got = get_bytes(s, keys.map_key("robot", "elevation") + "?layers=elevation", 2.0)
    if not got:
        return None
    m = decode(got[0][1], GridMap)
    ix, iy = geometry_of(m).index_of(np.array([1.5, 1.5]))
    v = float(m.layers["elevation"][int(ix), int(iy)])
    return v if np.isfinite(v) else None


def test_no_sim_takes_a_cloud_from_an_outside_client(system_no_sim: Running) -> None:
    wait_for(lambda: get_json(system_no_sim.api + "/health"), 30.0, 0.5, "the fuser's API")
    with open_session(ZenohSettings(mode="client", connect=[system_no_sim.router])) as s:
        assert wait_for(lambda: elevation_at(s, 0.42), 20.0, 0.3, "the cloud on the map") == pytest.approx(
            0.42, abs=1e-4)
        m = decode(get_bytes(s, keys.map_key("robot", "elevation"), 2.0)[0][1], GridMap)
        ix, iy = geometry_of(m).index_of(np.array([-1.5, -1.5]))
        assert np.isnan(m.layers["elevation"][int(ix), int(iy)])


@pytest.mark.skipif(not CONTRACT_CHECK.exists() and not os.environ.get("CI"),
                    reason="shared/tools/contract_check.py is not beside the repo (CI always has it)")
def test_no_sim_passes_the_contract_check(system_no_sim: Running) -> None:
    wait_for(lambda: get_json(system_no_sim.api + "/health"), 30.0, 0.5, "the fuser's API")
    out = subprocess.run([sys.executable, str(CONTRACT_CHECK), system_no_sim.router], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    assert " 0 failed" in out.stdout
