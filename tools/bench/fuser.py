"""``tta bench fuser``: the fuser's fusion step (:class:`services.fuser.fusion.Fusion`), REST
map-serving latency under load, and end-to-end latency of the running system (milliseconds unless the
name says otherwise)."""

from __future__ import annotations

import dataclasses
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import msgpack
import numpy as np

from common import keys
from common import layers as L
from common.geometry import R_BODY_OPTICAL, GridGeometry, rot_y, rot_z, translation
from common.gridmap import geometry_of
from common.kernels import evidence
from common.kernels.features import compute_features
from common.kernels.semantic import label_cells
from common.messages import GridMap, SemanticImage, decode
from common.settings import Tunables, ZenohSettings
from common.timing import median, ms_since, percentile, timed
from common.transport import open_session
from services.fuser.fusion import Fusion, score_layers
from tools.bench.base import Benchmark
from tools.launch import start_system


def _elevation(rng: np.random.Generator) -> GridMap:
    g = GridGeometry.centered((0.0, 0.0), (10.0, 10.0), 0.05)
    elev = rng.normal(0, 0.02, g.shape).astype(np.float32)
    return GridMap(stamp_ns=1, frame_id="odom", resolution=0.05, origin=g.origin_xy_m, shape=g.shape,
                   robot_xy=(0.0, 0.0), seq=1, layers={L.ELEVATION: elev, **compute_features(elev, 0.05)})


def _semantic(camera: str, yaw_deg: float, stamp: int, rng: np.random.Generator) -> SemanticImage:
    K = np.array([[320.0, 0, 320], [0, 320.0, 180], [0, 0, 1]])
    T = rot_z(np.radians(yaw_deg)) @ translation(0.2, 0.0, 0.6) @ rot_y(np.radians(20)) @ R_BODY_OPTICAL
    return SemanticImage(stamp_ns=stamp, frame_id=f"camera_{camera}", camera=camera,
                         classes=rng.integers(0, 13, (360, 640), dtype=np.uint8), K=K, dist=np.zeros(5),
                         T_odom_camera=T, model="bench", tier="sparse", density=0.0, latency_ms=0.0,
                         confidence=np.ones((360, 640), np.float32))


def bench_kernel(repeat: int) -> dict[str, float]:
    """Fusing a 200 x 200 map with three new 640 x 360 semantic images, as the fuser does per update."""
    rng = np.random.default_rng(0)
    elev, t = _elevation(rng), Tunables()
    fusion = Fusion(stale_after_s=1e9)
    pool = [[_semantic(c, y, 0, rng) for c, y in (("front", 0), ("right", -90), ("rear", 180))] for _ in range(4)]
    stamp = iter(range(1, 1 << 62))

    def once() -> None:
        k = next(stamp)  # new stamps: every image is new to the evidence, as after a camera round
        for s in pool[k % len(pool)]:
            fusion.add_semantic(dataclasses.replace(s, stamp_ns=k), 0.0)
        fusion.fuse(elev, t, time.monotonic())

    geom, values = geometry_of(elev), evidence.empty(elev.shape)

    def reference() -> None:
        """The same update without the block grid: every 5 cm cell projected and summarised."""
        nonlocal values
        values *= np.float32(0.9)
        for s in pool[0]:
            lab = label_cells(elev.layers[L.ELEVATION], geom, s.classes, s.confidence, s.K, s.dist, s.T_odom_camera)
            values = evidence.accumulate(values, lab.class_id, lab.confidence, 1.0)
        cid, conf = evidence.summarize(values)
        score_layers(elev, cid, conf, t, cameras_fresh=True)

    fast = median(timed(once, repeat, warmup=10))
    ref = median(timed(reference, max(3, repeat // 4), warmup=2))
    return {"fuse_200x200_3cams_640x360_ms": fast, "fuse_reference_per_cell_ms": ref, "fuse_speedup_x": ref / fast}


def wait_for_fused(api: str, timeout_s: float = 60.0) -> None:
    """Wait until ``api`` serves a fused map; RuntimeError after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if httpx.get(api + "/maps/fused", timeout=2.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.5)
    raise RuntimeError("no fused map within the timeout")


def bench_system(requests: int, concurrency: int, e2e_s: float) -> dict[str, float]:
    """REST latency under a bounded load, and cloud-to-fused-map latency with the simulator running."""
    system = start_system()
    fig: dict[str, float] = {}
    try:
        wait_for_fused(system.api)
        fig.update(_e2e(system.router, e2e_s))
        fig.update(_rest_load(system.api, requests, concurrency))
    finally:
        system.stop()
    return fig


def _rest_load(api: str, requests: int, concurrency: int) -> dict[str, float]:
    lat: list[float] = []
    lock = threading.Lock()

    def worker(n: int) -> None:
        with httpx.Client(timeout=5.0) as c:
            for _ in range(n):
                t0 = time.perf_counter()
                r = c.get(api + "/maps/fused")
                dt = ms_since(t0)
                if r.status_code == 200:
                    with lock:
                        lat.append(dt)

    t0 = time.perf_counter()
    with ThreadPoolExecutor(concurrency) as pool:
        list(pool.map(worker, [requests // concurrency] * concurrency))
    wall = time.perf_counter() - t0
    return {"rest_maps_fused_p50_ms": percentile(lat, 50), "rest_maps_fused_p99_ms": percentile(lat, 99),
            "rest_requests_per_s": len(lat) / wall, "rest_concurrency": float(concurrency)}


def _e2e(router: str, duration_s: float) -> dict[str, float]:
    """Arrival of each LiDAR cloud vs. arrival of the first fused map stamped with it."""
    clouds: dict[int, float] = {}
    lat: list[float] = []
    with open_session(ZenohSettings(mode="client", connect=[router])) as s:
        def on_cloud(sample: object) -> None:
            t = time.perf_counter()
            clouds[int(msgpack.unpackb(sample.payload.to_bytes(), raw=False)["stamp_ns"])] = t  # type: ignore

        def on_fused(sample: object) -> None:
            t = time.perf_counter()
            m = decode(sample.payload.to_bytes(), GridMap)  # type: ignore[attr-defined]
            t_cloud = clouds.pop(m.stamp_ns, None)
            if t_cloud is not None:
                lat.append((t - t_cloud) * 1e3)

        subs = [s.declare_subscriber(keys.lidar("robot", "front"), on_cloud),
                s.declare_subscriber(keys.map_key("robot", "fused"), on_fused)]
        time.sleep(duration_s)
        for sub in subs:
            sub.undeclare()
    if not lat:
        raise RuntimeError("no fused map could be matched to a cloud")
    return {"e2e_cloud_to_fused_p50_ms": percentile(lat, 50),
            "e2e_cloud_to_fused_p99_ms": percentile(lat, 99), "e2e_samples": float(len(lat))}


TARGETS = {"fuse_200x200_3cams_640x360_ms": 5.0, "e2e_cloud_to_fused_p50_ms": 30.0, "e2e_cloud_to_fused_p99_ms": 60.0}


FIGURES = {
    "fuse_200x200_3cams_640x360_ms": "Fusion.fuse of a 200 x 200 map with three new 640 x 360 images [ms]",
    "fuse_reference_per_cell_ms": "the same update per 5 cm cell, without the 2 x 2 block grid [ms]",
    "fuse_speedup_x": "reference / fusion step",
    "e2e_cloud_to_fused_p50_ms": "tta up with the simulator: cloud published -> fused map received, p50 [ms]",
    "e2e_cloud_to_fused_p99_ms": "the same, p99 [ms]",
    "e2e_samples": "clouds matched to a fused map",
    "rest_maps_fused_p50_ms": "GET /maps/fused under load, p50 [ms]",
    "rest_maps_fused_p99_ms": "the same, p99 [ms]",
    "rest_requests_per_s": "GET /maps/fused answered per second",
    "rest_concurrency": "concurrent REST clients",
}


def run(quick: bool = False) -> dict[str, float]:
    fig = bench_kernel(3 if quick else 200)
    fig.update(bench_system(200 if quick else 2000, 4, 3.0 if quick else 20.0))
    return fig


BENCHMARK = Benchmark("fuser", "fusion step, REST under load, cloud-to-fused latency", FIGURES, TARGETS, run)
