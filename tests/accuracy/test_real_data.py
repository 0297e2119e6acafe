"""Accuracy on real sensor data against ground truth, with a budget table (figures: docs/mapper-real-data.md).

- VLP-16 (Debian mrpt-common, committed fixture): the mapped ground forms a plane at the expected height.
- LAS tile (laspy sdist, committed fixture): the class-2 (ground) elevation map matches the per-cell
  median of the same points.
- Stereo: SGBM disparity and depth against Middlebury ground truth, Aloe (Debian opencv-doc, fetched by
  scripts/fetch_data.py) and Motorcycle (scikit-image, offline).

Where data or an optional package is missing the test skips locally and fails when ``CI`` is set.
"""

from __future__ import annotations

import importlib
import logging
import os
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from common.geometry import GridGeometry
from common.kernels.projection import disparity_to_depth
from common.kernels.stereo import sgbm_disparity
from tools import mapping as offline
from tools.mapping import map_scans
from tools.readers import Scan, read_scans

log = logging.getLogger(__name__)
REPO = Path(__file__).resolve().parents[2]
REAL = REPO / "tests" / "data" / "real"
CACHE = Path(os.environ.get("TTA_DATA_CACHE", REPO / ".cache" / "tta-data"))

#: Budgets, each a margin beyond what was measured (docs/mapper-real-data.md has the measurements).
BUDGETS: dict[str, float] = {
    "vlp16_plane_height_min_m": -2.45, "vlp16_plane_height_max_m": -2.15,  # measured -2.30
    "vlp16_plane_tilt_max_deg": 2.0,  # measured 1.04
    "vlp16_plane_std_max_m": 0.06,  # measured 0.047
    "vlp16_inlier_share_min": 0.75,  # measured 0.86
    "vlp16_ground_cells_min": 900,  # measured 1,066 inliers of 1,236 candidates
    "las_mae_max_m": 0.010,  # measured 0.0057
    "las_p95_max_m": 0.035,  # measured 0.022
    "las_coverage_min": 0.99,  # measured 1.000
    "aloe_within3px_of_matched_min": 0.96,  # measured 0.973
    "aloe_within3px_of_gt_min": 0.68,  # measured 0.706 (unmatched GT pixels count as wrong)
    "moto_within3px_of_matched_min": 0.935,  # measured 0.948
    "moto_within3px_of_gt_min": 0.80,  # measured 0.826
    "moto_depth5pct_of_matched_min": 0.935,  # measured 0.949
    "moto_depth5pct_of_gt_min": 0.80,  # measured 0.827
}


def unavailable(why: str) -> None:
    if os.environ.get("CI"):
        pytest.fail(f"real test data unavailable in CI: {why}")
    pytest.skip(why)


def need(module: str) -> ModuleType:
    try:
        return importlib.import_module(module)
    except ImportError:
        unavailable(f"{module} is not installed (it comes with the test extra)")
        raise


@pytest.fixture(scope="session")
def aloe() -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.float32]]:
    """Middlebury Aloe from Debian opencv-doc, fetched once into the cache (scripts/fetch_data.py)."""
    out = subprocess.run([sys.executable, str(REPO / "scripts" / "fetch_data.py")], capture_output=True, text=True,
                         timeout=600, check=False)
    folder = CACHE / "opencv-doc"
    if out.returncode != 0:
        unavailable(f"scripts/fetch_data.py failed: {out.stderr.strip()[-600:]}")
    left, right = (cv2.cvtColor(cv2.imread(str(folder / n)), cv2.COLOR_BGR2RGB) for n in ("aloeL.jpg", "aloeR.jpg"))
    gt = cv2.imread(str(folder / "aloeGT.png"), cv2.IMREAD_UNCHANGED).astype(np.float32)
    gt[gt == 0] = np.nan
    return left, right, gt


@pytest.fixture(scope="module")
def vlp16() -> list[Scan]:
    return list(read_scans(REAL / "vlp16_one_revolution.pcap"))


def ransac_plane(P: NDArray[np.float64], threshold_m: float, iters: int = 300,
                 seed: int = 0) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Plane ``z = a x + b y + c`` (coefficients) and inlier mask: seeded RANSAC, then least squares."""
    rng = np.random.default_rng(seed)
    best = np.zeros(len(P), bool)
    for _ in range(iters):
        a, b, c = P[rng.choice(len(P), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-9 or abs(n[2]) / norm < 0.95:  # degenerate or steeper than ~18 deg: not ground
            continue
        inl = np.abs((P - a) @ (n / norm)) < threshold_m
        if inl.sum() > best.sum():
            best = inl
    A = np.column_stack([P[best, 0], P[best, 1], np.ones(int(best.sum()))])
    coef, *_ = np.linalg.lstsq(A, P[best, 2], rcond=None)
    return coef, best


def test_vlp16_ground_cells_form_a_plane_at_the_expected_height(vlp16: list[Scan],
                                                                record_property: Any) -> None:
    """Map at 0.1 m, 40 m x 40 m around the sensor. Ground candidates: cells 4-20 m away (the -15 deg
    beam meets the ground at ~7.5 m, the -7 deg beam at ~16 m) within 0.3 m of the low-elevation mode;
    plane by RANSAC (0.1 m inlier band)."""
    geom, layers = map_scans(vlp16, 0.1, (40.0, 40.0), (0.0, 0.0))
    e = layers["elevation"].astype(np.float64)
    x, y = geom.cell_centers()
    ring = (np.hypot(x, y) >= 4.0) & (np.hypot(x, y) <= 20.0) & np.isfinite(e)
    low = e[ring][(e[ring] > -3.0) & (e[ring] < -1.5)]
    hist, edges = np.histogram(low, bins=np.arange(-3.0, -1.5, 0.05))
    mode = edges[hist.argmax()] + 0.025
    cand = ring & (np.abs(e - mode) < 0.3)
    P = np.column_stack([x[cand], y[cand], e[cand]])
    coef, inliers = ransac_plane(P, 0.1)
    resid = P[:, 2] - P[:, :2] @ coef[:2] - coef[2]
    height, tilt = float(coef[2]), float(np.degrees(np.arctan(np.hypot(coef[0], coef[1]))))
    std = float(resid[inliers].std())
    m = {"ground_mode_m": mode, "plane_height_m": height, "tilt_deg": tilt, "std_m": std,
         "inlier_share": float(inliers.mean()), "ground_cells": int(inliers.sum()), "candidates": len(P)}
    for k, v in m.items():
        record_property(k, v)
    log.info("VLP-16 ground plane: %s", m)
    assert BUDGETS["vlp16_plane_height_min_m"] < height < BUDGETS["vlp16_plane_height_max_m"], m
    assert tilt < BUDGETS["vlp16_plane_tilt_max_deg"], m
    assert std < BUDGETS["vlp16_plane_std_max_m"], m
    assert inliers.mean() > BUDGETS["vlp16_inlier_share_min"], m
    assert inliers.sum() > BUDGETS["vlp16_ground_cells_min"], m


def cell_median(points_odom: NDArray[np.float64], geom: GridGeometry) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Per-cell median height and point count of odom points on ``geom`` (NaN / 0 where empty)."""
    ix, iy = geom.index_of(points_odom[:, :2])
    inside = geom.contains(ix, iy)
    flat = ix[inside] * geom.shape[1] + iy[inside]
    order = np.argsort(flat, kind="stable")
    cells, start, count = np.unique(flat[order], return_index=True, return_counts=True)
    z = points_odom[inside, 2][order]
    med = np.full(geom.shape[0] * geom.shape[1], np.nan)
    med[cells] = [np.median(z[s:s + c]) for s, c in zip(start, count, strict=True)]
    n = np.zeros(geom.shape[0] * geom.shape[1], np.int64)
    n[cells] = count
    return med.reshape(geom.shape), n.reshape(geom.shape)


def test_las_ground_map_matches_the_rasterised_class2_points(record_property: Any) -> None:
    """0.5 m cells hold ~12 of the tile's 44 ground points per m^2; truth = their per-cell median
    (computed in float64 from the same points), compared over cells with >= 3 points."""
    need("laspy")
    tile = next(read_scans(REAL / "file_with_both_wkt_and_geotiff_vlrs.las"))
    assert tile.classification is not None
    ground = tile.classification == 2
    scan = Scan(tile.points[ground], tile.T_odom_sensor, sensor=tile.sensor, frame_id=tile.frame_id,
                sensor_origin_known=False)
    geom, layers = map_scans([scan], 0.5)
    truth, n = cell_median(tile.points[ground].astype(np.float64) + tile.T_odom_sensor[:3, 3], geom)
    cells = n >= 3
    e = layers["elevation"][cells].astype(np.float64)
    err = (e - truth[cells])[np.isfinite(e)]
    m = {"cells": int(cells.sum()), "points_per_cell_median": float(np.median(n[n > 0])),
         "coverage": float(np.isfinite(e).mean()), "mae_m": float(np.abs(err).mean()),
         "bias_m": float(err.mean()), "p95_m": float(np.percentile(np.abs(err), 95)), "max_m": float(np.abs(err).max())}
    for k, v in m.items():
        record_property(k, v)
    log.info("LAS class-2 map vs per-cell median: %s", m)
    assert m["coverage"] >= BUDGETS["las_coverage_min"], m
    assert m["mae_m"] < BUDGETS["las_mae_max_m"], m
    assert m["p95_m"] < BUDGETS["las_p95_max_m"], m


def disparity_scores(disp: NDArray[np.float32], gt: NDArray[np.float32], tol_px: float) -> tuple[float, float, float]:
    """(share of GT pixels with a match, share of matched GT pixels within tol, share of GT pixels within tol)."""
    known = np.isfinite(gt)
    matched = known & np.isfinite(disp)
    good = matched & (np.abs(disp - gt) < tol_px)
    return float(matched.sum() / known.sum()), float(good.sum() / matched.sum()), float(good.sum() / known.sum())


def test_aloe_sgbm_disparity_agrees_with_ground_truth(aloe: tuple[Any, Any, Any], record_property: Any) -> None:
    """Full-size Aloe (1282 x 1110, GT in px, max 211): 224 disparities, 5 px blocks, 3-way SGBM."""
    left, right, gt = aloe
    disp = sgbm_disparity(left, right, num_disparities=224, block_size=5)
    density, of_matched, of_gt = disparity_scores(disp, gt, 3.0)
    m = {"density": density, "within3px_of_matched": of_matched, "within3px_of_gt": of_gt}
    for k, v in m.items():
        record_property(k, v)
    log.info("Aloe SGBM: %s", m)
    assert of_matched > BUDGETS["aloe_within3px_of_matched_min"], m
    assert of_gt > BUDGETS["aloe_within3px_of_gt_min"], m


def test_motorcycle_sgbm_disparity_and_depth_agree_with_ground_truth(record_property: Any) -> None:
    """Middlebury 2014 Motorcycle at 1/4 size (scikit-image): f = 994.978 px, B = 193.001 mm,
    doffs = 31.086 px; 64 disparities (GT max 59.9 px), 5 px blocks."""
    skimage_data = need("skimage.data")
    left, right, gt = skimage_data.stereo_motorcycle()
    gt = np.where(np.isfinite(gt), gt, np.nan).astype(np.float32)
    disp = sgbm_disparity(left, right, num_disparities=64, block_size=5)
    density, of_matched, of_gt = disparity_scores(disp, gt, 3.0)
    f, b, doffs = 994.978, 0.193001, 31.086
    z, z_gt = disparity_to_depth(disp, f, b, doffs), disparity_to_depth(gt, f, b, doffs)
    known = np.isfinite(z_gt)
    matched = known & np.isfinite(z)
    close = matched & (np.abs(z - z_gt) < 0.05 * z_gt)
    m = {"density": density, "within3px_of_matched": of_matched, "within3px_of_gt": of_gt,
         "depth5pct_of_matched": float(close.sum() / matched.sum()),
         "depth5pct_of_gt": float(close.sum() / known.sum()),
         "gt_depth_range_m": (float(np.nanmin(z_gt)), float(np.nanmax(z_gt)))}
    for k, v in m.items():
        record_property(k, v)
    log.info("Motorcycle SGBM: %s", m)
    assert of_matched > BUDGETS["moto_within3px_of_matched_min"], m
    assert of_gt > BUDGETS["moto_within3px_of_gt_min"], m
    assert m["depth5pct_of_matched"] > BUDGETS["moto_depth5pct_of_matched_min"], m
    assert m["depth5pct_of_gt"] > BUDGETS["moto_depth5pct_of_gt_min"], m


def test_tta_map_writes_every_layer_and_the_geometry(tmp_path: Path) -> None:
    """``tta map`` on the real pcap: OUT.npz holds the layers plus resolution/origin/shape; one PNG each."""
    rc = offline.main([str(REAL / "vlp16_one_revolution.pcap"), "-o", str(tmp_path / "vlp"), "--resolution", "0.2",
                       "--length", "30", "20", "--center", "1", "0"])
    assert rc == 0
    with np.load(tmp_path / "vlp.npz") as z:
        layers = [str(n) for n in z["layers"]]
        assert {"elevation", "variance", "n_points", "slope_deg", "step_m", "roughness_m"} <= set(layers)
        assert z["shape"].tolist() == [150, 100] and float(z["resolution"]) == 0.2
        geom = GridGeometry(0.2, (150, 100), tuple(z["origin"]))
        np.testing.assert_allclose(geom.center_xy_m, (1.0, 0.0), atol=1e-9)
        assert z["elevation"].shape == (150, 100) and np.isfinite(z["elevation"]).sum() > 1000
    assert sorted(p.stem for p in (tmp_path / "vlp_png").glob("*.png")) == sorted(layers)
    assert offline.main([str(tmp_path / "nothing.pcd"), "-o", str(tmp_path / "x")]) == 1
