"""``tta bench mapper``: speed figures of the mapper on this machine, side by side with a reference.

Prints a readable table and one JSON object of named figures (medians in ms unless named otherwise).
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np
from numpy.typing import NDArray

from common.elevation import ElevationMap, ElevationParams
from common.kernels.features import compute_features
from common.kernels.noise import lidar_variance
from common.timing import median, timed
from services.mapper.reference import PointwiseMap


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
    params = ElevationParams()  # 10 m x 10 m at 0.05 m: 200 x 200
    origin = np.array([0.0, 0.0, 0.8])
    scan = vlp16_scan(rng)
    var = lidar_variance(scan, origin, 0.03, 0.001)
    m = ElevationMap(params)
    inside = np.abs(scan[:, :2]).max(axis=1) < 5.0
    fig: dict[str, float] = {"scan_points": float(len(scan)), "scan_points_in_map": float(inside.sum())}
    fig["scan_integrate_ms"] = median(timed(lambda: m.integrate(scan, var, 0.0), repeat))
    fig["scan_integrate_with_clearing_ms"] = median(
        timed(lambda: m.integrate(scan, var, 0.0, ray_origin=origin), repeat))
    fig["scan_noise_model_ms"] = median(timed(lambda: lidar_variance(scan, origin, 0.03, 0.001), repeat))
    ref = PointwiseMap(params)
    ref_ms = timed(lambda: ref.add(scan, var), 3, warmup=1)
    fig["scan_reference_pointwise_ms"] = median(ref_ms)
    fig["scan_speedup_vs_reference"] = fig["scan_reference_pointwise_ms"] / fig["scan_integrate_ms"]
    big = np.c_[rng.uniform(-5, 5, (big_points, 2)), rng.normal(0, 0.03, big_points)].astype(np.float32)
    big_var = np.full(len(big), 9e-4, np.float32)
    fig["cloud_big_integrate_ms"] = median(timed(lambda: m.integrate(big, big_var, 0.0), max(5, repeat // 5)))
    ref_big = PointwiseMap(params)
    n_ref = min(100_000, big_points)
    fig["cloud_big_reference_pointwise_ms"] = median(timed(lambda: ref_big.add(big[:n_ref], big_var[:n_ref]), 1, 0)) \
        * (len(big) / n_ref)
    fig["cloud_big_points"] = float(big_points)
    fig["points_per_s_millions"] = len(big) / fig["cloud_big_integrate_ms"] / 1e3
    for n in (200, 1000):
        elev = _terrain(n, rng)
        fig[f"features_{n}x{n}_ms"] = median(timed(lambda e=elev: compute_features(e, 0.05), repeat))
    return fig


def _terrain(n: int, rng: np.random.Generator) -> NDArray[np.float32]:
    x = np.linspace(0, 2 * math.pi, n)
    e = (0.2 * np.sin(x)[:, None] * np.cos(x)[None, :] + rng.normal(0, 0.01, (n, n))).astype(np.float32)
    e[rng.random((n, n)) < 0.1] = np.nan
    return e


TARGETS = {"scan_integrate_ms": 3.0, "cloud_big_integrate_ms": 40.0, "features_200x200_ms": 2.0,
           "features_1000x1000_ms": 50.0}


def table(fig: dict[str, float], targets: dict[str, float]) -> str:
    lines = [f"{'figure':40s} {'value':>12s} {'target':>8s}"]
    for k, v in fig.items():
        t = targets.get(k)
        lines.append(f"{k:40s} {v:12.3f} {('< ' + format(t, 'g')) if t else '':>8s}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    quick = "--quick" in args  # a smoke run for tests: few repeats, 100k instead of 1M points
    what = next((a for a in args if not a.startswith("-")), "mapper")
    if what == "mapper":
        fig, targets = (bench_mapper(repeat=3, big_points=100_000) if quick else bench_mapper()), TARGETS
    elif what == "fuser":
        from tta import bench_fuser

        fig, targets = bench_fuser.run(quick), bench_fuser.TARGETS
    elif what == "segmenter":
        from services.segmenter import bench as bench_segmenter

        fig, targets = bench_segmenter.run(quick), bench_segmenter.TARGETS
    else:
        sys.stderr.write(f"unknown benchmark {what!r}; known: mapper, fuser, segmenter\n")
        return 2
    sys.stdout.write(table(fig, targets) + "\n" + json.dumps({"bench": what, **fig}) + "\n")
    return 0
