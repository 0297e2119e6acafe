"""``tta bench mapper``: speed figures of the mapper's core on this machine, side by side with a
per-point reference filter (medians in ms unless named otherwise)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from functools import partial

import numpy as np
import zenoh
from numpy.typing import NDArray

from common import keys
from common.elevation import ElevationMap
from common.kernels.features import compute_features
from common.kernels.noise import lidar_variance
from common.messages import GridMap, PointCloud, decode, encode
from common.settings import ZenohSettings
from common.timing import median, percentile, timed
from common.transport import open_session, publisher
from services.mapper.core import MapBuilder
from services.mapper.settings import MapperParams
from tools.bench.base import Benchmark
from tools.launch import free_port
from tools.reference_maps import PointwiseMap


def vlp16_scan(rng: np.random.Generator, origin_z: float = 0.8, azimuth_step_deg: float = 0.2,
               wall_m: float = 8.0) -> NDArray[np.float32]:
    """A VLP-16-like revolution (16 beams, -15..15 deg): lower beams hit the ground, upper a wall.

    About 28,800 points, range noise 3 cm, in a frame whose origin is the sensor footprint.
    """
    el = np.radians(np.linspace(-15.0, 15.0, 16))
    az = np.radians(np.arange(0.0, 360.0, azimuth_step_deg))
    E, A = np.meshgrid(el, az, indexing="ij")
    r = np.where(E < 0, origin_z / np.tan(-np.minimum(E, -1e-6)), wall_m / np.cos(E))
    r = np.minimum(r, wall_m / np.cos(E)) + rng.normal(0.0, 0.03, E.shape)
    pts = np.stack([r * np.cos(E) * np.cos(A), r * np.cos(E) * np.sin(A), origin_z + r * np.sin(E)], axis=-1)
    return pts.reshape(-1, 3).astype(np.float32)


def ground_cloud(rng: np.random.Generator, n: int, origin: NDArray[np.float64]) -> NDArray[np.float32]:
    """``n`` returns from flat ground over the 10 m x 10 m map, as a dense LiDAR sees it from ``origin``:
    3 cm range noise along each ray (the noise model the mapper assumes)."""
    ground = np.c_[rng.uniform(-5, 5, (n, 2)), np.zeros(n)]
    ray = ground - origin
    ray *= (1.0 + rng.normal(0.0, 0.03, n) / np.linalg.norm(ray, axis=1))[:, None]
    out: NDArray[np.float32] = (origin + ray).astype(np.float32)
    return out


def bench_mapper(repeat: int = 30, big_points: int = 1_000_000) -> dict[str, float]:
    rng = np.random.default_rng(0)
    params = MapperParams()  # 10 m x 10 m at 0.05 m: 200 x 200
    origin = np.array([0.0, 0.0, 0.8])
    scan = vlp16_scan(rng)
    var = lidar_variance(scan, origin, params.lidar_range_sigma_m, params.lidar_angular_sigma_rad)
    m = ElevationMap(params.elevation)
    inside = np.abs(scan[:, :2]).max(axis=1) < 5.0
    fig: dict[str, float] = {"scan_points": float(len(scan)), "scan_points_in_map": float(inside.sum())}
    fig["scan_integrate_ms"] = median(timed(lambda: m.integrate(scan, var, 0.0), repeat))
    fig["scan_integrate_with_clearing_ms"] = median(
        timed(lambda: m.integrate(scan, var, 0.0, ray_origin=origin), repeat))
    fig["scan_noise_model_ms"] = median(timed(lambda: lidar_variance(scan, origin, 0.03, 0.001), repeat))
    cloud = _cloud(scan, origin)
    builder = MapBuilder(params)
    fig["scan_message_add_ms"] = median(timed(lambda: builder.add(cloud, 0.0), repeat))
    fig["snapshot_ms"] = median(timed(lambda: builder.snapshot(0.0), repeat))
    ref = PointwiseMap(params.elevation)
    fig["scan_reference_pointwise_ms"] = median(timed(lambda: ref.add(scan, var), 3, warmup=1))
    fig["scan_speedup_vs_reference"] = fig["scan_reference_pointwise_ms"] / fig["scan_integrate_ms"]
    big = ground_cloud(rng, big_points, origin)
    big_var = lidar_variance(big, origin, params.lidar_range_sigma_m, params.lidar_angular_sigma_rad)
    fig["cloud_big_integrate_ms"] = median(timed(lambda: m.integrate(big, big_var, 0.0), max(5, repeat // 5)))
    big_cloud = _cloud(big, origin)
    fig["cloud_big_message_add_ms"] = median(timed(lambda: builder.add(big_cloud, 0.0), max(5, repeat // 5)))
    ref_big = PointwiseMap(params.elevation)
    n_ref = min(100_000, big_points)
    fig["cloud_big_reference_pointwise_ms"] = median(timed(lambda: ref_big.add(big[:n_ref], big_var[:n_ref]), 1, 0)) \
        * (len(big) / n_ref)
    fig["cloud_big_points"] = float(big_points)
    fig["points_per_s_millions"] = len(big) / fig["cloud_big_integrate_ms"] / 1e3
    for n in (200, 1000):
        elev = _terrain(n, rng)
        fig[f"features_{n}x{n}_ms"] = median(timed(partial(compute_features, elev, 0.05), repeat))
    fig.update(bench_blackbox({"scan": scan, "cloud_big": big}, samples=max(5, repeat)))
    return fig


def _cloud(points: NDArray[np.float32], origin: NDArray[np.float64], stamp_ns: int = 1) -> PointCloud:
    """``points`` (odom) as the PointCloud message a driver would publish from a sensor at ``origin``."""
    T = np.eye(4)
    T[:3, 3] = origin
    return PointCloud(stamp_ns=stamp_ns, frame_id="lidar", sensor="bench", kind="lidar",
                      points=np.ascontiguousarray(points - origin.astype(np.float32)), T_odom_sensor=T)


def bench_blackbox(clouds: dict[str, NDArray[np.float32]], samples: int, timeout_s: float = 90.0) -> dict[str, float]:
    """The mapper as a client sees it: a router and the mapper process on loopback; each cloud is
    published on a LiDAR key and timed until the ``map/elevation`` update stamped with it arrives (one
    cloud in flight at a time). Figures ``blackbox_<name>_p50_ms`` / ``_p99_ms`` per cloud."""
    router = f"tcp/127.0.0.1:{free_port()}"
    env = {**os.environ, "TTA_ZENOH__MODE": "client", "TTA_ZENOH__CONNECT": json.dumps([router]),
           "TTA_HTTP__HOST": "127.0.0.1", "TTA_HTTP__PORT": str(free_port()), "TTA_LOG_LEVEL": "warning"}
    py = sys.executable
    procs = [subprocess.Popen([py, "-m", "tta.cli", "router", "--listen", router], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)]
    fig: dict[str, float] = {}
    try:
        with open_session(ZenohSettings(mode="client", connect=[router], connect_timeout_ms=30_000)) as s:
            procs.append(subprocess.Popen([py, "-m", "services.mapper"], env=env, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL))
            arrived: dict[int, float] = {}
            got = threading.Condition()

            def on_map(sample: zenoh.Sample) -> None:
                t = time.perf_counter()
                stamp = decode(sample.payload.to_bytes(), GridMap).stamp_ns
                with got:
                    arrived[stamp] = t
                    got.notify_all()

            sub = s.declare_subscriber(keys.map_key("robot", "elevation"), on_map)
            pub = publisher(s, keys.lidar("robot", "bench"), drop=False)
            origin = np.array([0.0, 0.0, 0.8])
            stamp = 0

            def once(points: NDArray[np.float32], wait_s: float) -> float | None:
                nonlocal stamp
                stamp += 1
                payload = encode(_cloud(points, origin, stamp))
                t0 = time.perf_counter()
                pub.put(payload)
                with got:
                    got.wait_for(lambda: stamp in arrived, timeout=wait_s)
                    t = arrived.get(stamp)
                return None if t is None else (t - t0) * 1e3

            deadline = time.monotonic() + timeout_s  # the mapper process starts and subscribes
            small = next(iter(clouds.values()))
            while once(small, 1.0) is None:
                if time.monotonic() > deadline:
                    raise RuntimeError("the mapper published no map within the timeout")
            for name, points in clouds.items():
                once(points, timeout_s)  # warm-up
                lat = [x for x in (once(points, timeout_s) for _ in range(samples)) if x is not None]
                if not lat:
                    raise RuntimeError(f"no map update for the {name} cloud")
                fig[f"blackbox_{name}_p50_ms"] = percentile(lat, 50)
                fig[f"blackbox_{name}_p99_ms"] = percentile(lat, 99)
            sub.undeclare()
            pub.undeclare()
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
    return fig


def _terrain(n: int, rng: np.random.Generator) -> NDArray[np.float32]:
    x = np.linspace(0, 2 * math.pi, n)
    e = (0.2 * np.sin(x)[:, None] * np.cos(x)[None, :] + rng.normal(0, 0.01, (n, n))).astype(np.float32)
    e[rng.random((n, n)) < 0.1] = np.nan
    return e


TARGETS = {"scan_integrate_ms": 3.0, "cloud_big_integrate_ms": 40.0, "features_200x200_ms": 2.0,
           "features_1000x1000_ms": 50.0, "blackbox_scan_p50_ms": 15.0, "blackbox_cloud_big_p50_ms": 100.0}

FIGURES = {
    "scan_points": "points in the VLP-16-like scan",
    "scan_points_in_map": "of them inside the 10 m x 10 m map",
    "scan_integrate_ms": "ElevationMap.integrate of the scan, no ray clearing [ms]",
    "scan_integrate_with_clearing_ms": "the same with ray clearing [ms]",
    "scan_noise_model_ms": "LiDAR height variance of every point [ms]",
    "scan_message_add_ms": "MapBuilder.add of the scan as a PointCloud (noise model, clearing, fusion) [ms]",
    "snapshot_ms": "MapBuilder.snapshot: base and feature layers as a GridMap [ms]",
    "scan_reference_pointwise_ms": "the same scan through the per-point sequential reference filter [ms]",
    "scan_speedup_vs_reference": "reference / scan_integrate_ms",
    "cloud_big_integrate_ms": "ElevationMap.integrate of the big cloud [ms]",
    "cloud_big_message_add_ms": "MapBuilder.add of the big cloud as a PointCloud [ms]",
    "cloud_big_reference_pointwise_ms": "reference filter, big cloud (extrapolated from 100k points) [ms]",
    "cloud_big_points": "points in the big cloud",
    "points_per_s_millions": "big cloud points integrated per second [millions]",
    "features_200x200_ms": "slope, step, roughness of a 200 x 200 map [ms]",
    "features_1000x1000_ms": "the same, 1000 x 1000 [ms]",
    "blackbox_scan_p50_ms": "mapper process over loopback Zenoh: scan published -> its map/elevation update, p50 [ms]",
    "blackbox_scan_p99_ms": "the same, p99 [ms]",
    "blackbox_cloud_big_p50_ms": "the same for the big cloud, p50 [ms]",
    "blackbox_cloud_big_p99_ms": "the same, p99 [ms]",
}


def run(quick: bool = False) -> dict[str, float]:
    return bench_mapper(repeat=3, big_points=100_000) if quick else bench_mapper()


BENCHMARK = Benchmark("mapper", "elevation map integration, the mapper's message step, features", FIGURES,
                      TARGETS, run)
