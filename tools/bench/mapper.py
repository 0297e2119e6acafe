"""``tta bench mapper``: speed figures of the mapper's core on this machine, side by side with a
per-point reference filter (medians in ms unless named otherwise)."""

from __future__ import annotations

import math
from functools import partial

import numpy as np
from numpy.typing import NDArray

from common.elevation import ElevationMap
from common.kernels.features import compute_features
from common.kernels.noise import lidar_variance
from common.messages import PointCloud
from common.timing import median, timed
from services.mapper.core import MapBuilder
from services.mapper.settings import MapperParams
from tools.bench.base import Benchmark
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
    big = np.c_[rng.uniform(-5, 5, (big_points, 2)), rng.normal(0, 0.03, big_points)].astype(np.float32)
    big_var = np.full(len(big), 9e-4, np.float32)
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
    return fig


def _cloud(points: NDArray[np.float32], origin: NDArray[np.float64]) -> PointCloud:
    """``points`` (odom) as the PointCloud message a driver would publish from a sensor at ``origin``."""
    T = np.eye(4)
    T[:3, 3] = origin
    return PointCloud(stamp_ns=1, frame_id="lidar", sensor="bench", kind="lidar",
                      points=np.ascontiguousarray(points - origin.astype(np.float32)), T_odom_sensor=T)


def _terrain(n: int, rng: np.random.Generator) -> NDArray[np.float32]:
    x = np.linspace(0, 2 * math.pi, n)
    e = (0.2 * np.sin(x)[:, None] * np.cos(x)[None, :] + rng.normal(0, 0.01, (n, n))).astype(np.float32)
    e[rng.random((n, n)) < 0.1] = np.nan
    return e


TARGETS = {"scan_integrate_ms": 3.0, "cloud_big_integrate_ms": 40.0, "features_200x200_ms": 2.0,
           "features_1000x1000_ms": 50.0}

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
}


def run(quick: bool = False) -> dict[str, float]:
    return bench_mapper(repeat=3, big_points=100_000) if quick else bench_mapper()


BENCHMARK = Benchmark("mapper", "elevation map integration, the mapper's message step, features", FIGURES,
                      TARGETS, run)
