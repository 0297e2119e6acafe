"""The probabilistic elevation map: every branch of the height update with hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from common.elevation import ElevationMap, ElevationParams
from common.kernels.noise import lidar_variance, pose_variance, stereo_variance

P = ElevationParams(resolution_m=0.1, length_m=(2.0, 2.0), min_variance_m2=1e-6, max_variance_m2=1.0,
                    mahalanobis_threshold=2.5)


def at(m: ElevationMap, x: float, y: float) -> tuple[float, float]:
    ix, iy = m.geom.index_of(np.array([x, y]))
    return float(m.h[ix, iy]), float(m.var[ix, iy])


def one(x: float, y: float, z: float) -> np.ndarray:
    return np.array([[x, y, z]], np.float32)


def test_unknown_cell_takes_the_measurement() -> None:
    m = ElevationMap(P)
    m.integrate(one(0.3, 0.2, 0.2), np.array([0.01]), now_s=0.0)
    assert at(m, 0.3, 0.2) == pytest.approx((0.2, 0.01))
    assert np.isnan(at(m, -0.5, -0.5)[0])  # the rest stays unknown
    assert np.count_nonzero(np.isfinite(m.h)) == 1


def test_inlier_is_a_kalman_update() -> None:
    m = ElevationMap(P)
    m.integrate(one(0, 0, 0.0), np.array([0.01]), 0.0)
    m.integrate(one(0, 0, 0.1), np.array([0.01]), 0.0)  # d = 0.1 / sqrt(0.02) = 0.71
    assert at(m, 0, 0) == pytest.approx((0.05, 0.005))
    m.integrate(one(0, 0, 0.2), np.array([0.005]), 0.0)  # (0.005*0.05 + 0.005*0.2) / 0.01
    assert at(m, 0, 0) == pytest.approx((0.125, 0.0025))


def test_a_taller_surface_is_taken_on_consistent_evidence_only() -> None:
    m = ElevationMap(P)
    m.integrate(one(0, 0, 0.0), np.array([1e-4]), 0.0)
    # d = 0.5 / sqrt(1e-4 + 2e-4 + 0.005^2) = 27.7: one such measurement leaves the height, and only
    # makes the cell less certain (+ multi_height_noise_m2)...
    stats = m.integrate(one(0, 0, 0.5), np.array([2e-4]), 0.0)
    assert at(m, 0, 0) == pytest.approx((0.0, 1e-4 + 4e-4)) and stats.reset == 0
    stats = m.integrate(one(0, 0, 0.5), np.array([2e-4]), 0.0)  # ...the second in a row is taken
    assert at(m, 0, 0) == pytest.approx((0.5, 2e-4))
    assert stats.reset == 1


def test_a_stray_high_return_does_not_move_the_cell() -> None:
    m = ElevationMap(P)
    m.integrate(one(0, 0, 0.0), np.array([1e-4]), 0.0)
    m.integrate(one(0, 0, 0.5), np.array([1e-4]), 0.0)  # a stray return
    m.integrate(one(0, 0, 0.0), np.array([1e-4]), 0.0)  # the ground again: the run is broken
    m.integrate(one(0, 0, 0.5), np.array([1e-4]), 0.0)
    assert at(m, 0, 0)[0] == pytest.approx(0.0, abs=1e-6)


def flat_views(model_sigma_m: float, views: int = 100) -> tuple[ElevationMap, int]:
    """``views`` scans of flat ground (one point per 10 cm cell, true noise 2 cm, modelled as
    ``model_sigma_m``); the map and the number of resets they caused."""
    rng = np.random.default_rng(0)
    m = ElevationMap(ElevationParams(resolution_m=0.1, length_m=(2.0, 2.0)))
    g = np.arange(20) * 0.1 - 0.95
    x, y = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    resets = 0
    for _ in range(views):
        z = rng.normal(0.0, 0.02, len(x))
        resets += m.integrate(np.c_[x, y, z].astype(np.float32), np.full(len(x), model_sigma_m**2), 0.0).reset
    return m, resets


def test_repeated_views_of_flat_ground_average_down() -> None:
    m, resets = flat_views(0.02)
    assert resets <= 10  # of 40000 cell updates: a 2.5-sigma draw twice in a row on one side
    assert abs(float(np.nanmean(m.h))) < 0.001  # unbiased: the mean over 400 cells of 100 views
    # one view: 0.02 m; 100 independent views: 0.002 m; each 2.5-sigma draw makes a cell less certain
    assert float(np.nanstd(m.h)) < 0.005


def test_an_optimistic_noise_model_is_rescaled_and_neither_biases_nor_resets() -> None:
    """The real noise (2 cm) is four times the modelled (5 mm): the innovations re-scale the model by ~16
    within a few scans; until then a few cells reset (a top-band reduction with an immediate reset took
    the top of the noise 2726 times here), and the cells still average down."""
    m, resets = flat_views(0.005)
    assert m.noise_scale[0] == pytest.approx(16.0, rel=0.3)
    assert resets <= 100  # of 40000 cell updates
    assert abs(float(np.nanmean(m.h))) < 0.001
    assert float(np.nanstd(m.h)) < 0.006


def test_a_much_lower_measurement_is_taken_on_consistent_evidence_only() -> None:
    m = ElevationMap(P)
    m.integrate(one(0, 0, 0.5), np.array([1e-4]), 0.0)
    for k in (1, 2):
        stats = m.integrate(one(0, 0, 0.0), np.array([1e-4]), 0.0)
        assert at(m, 0, 0) == pytest.approx((0.5, 1e-4 + k * 4e-4)) and stats.below == 1
    stats = m.integrate(one(0, 0, 0.0), np.array([1e-4]), 0.0)  # the third in a row
    assert at(m, 0, 0) == pytest.approx((0.0, 1e-4)) and stats.reset == 1


def test_variances_are_clamped_and_uncertain_cells_are_kept() -> None:
    p = ElevationParams(resolution_m=0.1, length_m=(2.0, 2.0), min_variance_m2=1e-4, max_variance_m2=0.01)
    m = ElevationMap(p)
    m.integrate(np.array([[0, 0, 0.0], [0.5, 0, 0.0]], np.float32), np.array([1e-8, 1.0]), 0.0)
    assert at(m, 0, 0)[1] == pytest.approx(1e-4) and at(m, 0.5, 0)[1] == pytest.approx(0.01)
    m.grow_variance(5.0)  # far past the bound: still in the map, at the bound
    assert at(m, 0, 0) == pytest.approx((0.0, 0.01))
    assert np.isnan(at(m, -0.5, 0)[1])  # unknown stays unknown


def test_a_cell_holds_the_top_surface_not_the_mean_of_an_edge() -> None:
    m = ElevationMap(P)
    # one cell straddling a 15 cm edge: 10 ground points and 10 on top, sigma 1 cm
    pts = np.array([[0.02, 0.0, 0.0]] * 10 + [[-0.02, 0.0, 0.15]] * 10, np.float32)
    m.integrate(pts, np.full(20, 1e-4), 0.0)
    assert at(m, 0, 0)[0] == pytest.approx(0.15)
    assert at(m, 0, 0)[1] == pytest.approx(1e-5)  # 10 points of 1e-4 in the top band


def test_a_two_surface_cell_takes_the_surface_over_its_centre() -> None:
    """The top of an edge that only reaches into the cell's far side (here its last 2 cm of 10) is not the
    cell's height; the ground that covers its centre is. A post over the centre keeps the top."""
    ground = [[x, y, 0.0] for x in (-0.04, -0.02, 0.0, 0.02) for y in (-0.03, 0.0, 0.03)]
    spill = [[0.045, y, 0.15] for y in (-0.03, 0.0, 0.03)]
    pts = np.array(ground + spill, np.float32)
    m = ElevationMap(P)
    m.integrate(pts, np.full(len(pts), 1e-4), 0.0)
    assert at(m, 0, 0)[0] == pytest.approx(0.0, abs=1e-6)
    always_top = ElevationMap(P.model_copy(update={"centre_surface": False}))
    always_top.integrate(pts, np.full(len(pts), 1e-4), 0.0)
    assert at(always_top, 0, 0)[0] == pytest.approx(0.15)
    post = np.array([[x, y, 0.0] for x in (-0.04, 0.04) for y in (-0.04, 0.0, 0.04)]
                    + [[0.005, 0.0, 0.3], [-0.005, 0.0, 0.3]], np.float32)
    m = ElevationMap(P)
    m.integrate(post, np.full(len(post), 1e-4), 0.0)
    assert at(m, 0, 0)[0] == pytest.approx(0.3)


def test_a_two_surface_cell_whose_top_band_holds_every_point_keeps_its_height() -> None:
    """The two-surface test is per cell (spread against the harmonic-mean deviation), the top band per
    point (5 sigma_i): a precise point over 30 vague ones 40 cm lower (sigma 1 and 10 cm, as stereo
    matches of one cell can be) is two surfaces whose top band holds all 31 points. Such a cell keeps
    the band's mean; an empty lower surface covers nothing (it once 'covered the centre', and the cell
    became unknown)."""
    # all in the cell's +x half, so the top's centroid lies off the centre (an empty surface's centroid
    # used to count as the centre itself)
    low = [[x, y, -0.3] for x in (0.02, 0.03, 0.04) for y in np.linspace(-0.04, 0.04, 10)]
    pts = np.array([[0.03, 0.0, 0.1], *low], np.float32)
    var = np.array([1e-4] + [1e-2] * 30)
    m = ElevationMap(P)
    cells, z, var_z, count = m.reduce_scan(pts, var)
    w = 1.0 / var
    assert len(cells) == 1 and count[0] == 31
    assert z[0] == pytest.approx(float((w * pts[:, 2]).sum() / w.sum()), abs=1e-6)
    m.integrate(pts, var, 0.0)
    assert np.isfinite(at(m, 0, 0)[0])


def test_points_of_a_scan_are_reduced_by_inverse_variance() -> None:
    m = ElevationMap(P)
    m.integrate(np.array([[0, 0, 0.0], [0, 0, 0.03]], np.float32), np.array([1e-4, 2e-4]), 0.0)
    # weights 1e4 and 5e3: z = (0 * 1e4 + 0.03 * 5e3) / 1.5e4 = 0.01; the model's 1 / 1.5e4 = 6.7e-5 is
    # below the points' own spread / n: s^2 = (1e4 * 0.01^2 + 5e3 * 0.02^2) / 1.5e4 = 2e-4, / 2 = 1e-4
    assert at(m, 0, 0) == pytest.approx((0.01, 1e-4))
    model_only = ElevationMap(P.model_copy(update={"empirical_variance": False}))
    model_only.integrate(np.array([[0, 0, 0.0], [0, 0, 0.03]], np.float32), np.array([1e-4, 2e-4]), 0.0)
    assert at(model_only, 0, 0) == pytest.approx((0.01, 1 / 1.5e4))


def test_correlated_points_count_as_fewer_measurements() -> None:
    pts = np.array([[0, 0, 0.0]] * 32, np.float32)
    a, b = ElevationMap(P), ElevationMap(P)
    a.integrate(pts, np.full(32, 1e-4), 0.0)
    b.integrate(pts, np.full(32, 1e-4), 0.0, independent_per_cell=8)
    assert at(a, 0, 0)[1] == pytest.approx(1e-4 / 32) and at(b, 0, 0)[1] == pytest.approx(1e-4 / 8)


def test_a_dense_scan_reads_the_height_at_the_cells_centre() -> None:
    """A camera's points of one cell: four at its centre at 0 m, four near its corners at 1 cm (one surface).
    LiDAR points average over the cell; a dense scan weights each point by exp(-d^2 / (2 (0.5 res)^2)), so
    the cell reads nearer the height at its centre; a cell with fewer than ``centre_kernel_min_points`` of
    them is averaged."""
    corners = [[sx * 0.04, sy * 0.04, 0.01] for sx in (-1, 1) for sy in (-1, 1)]
    pts = np.array([[0, 0, 0.0]] * 4 + corners, np.float32)
    k = np.exp(-(2 * 0.04**2) / (2 * 0.05**2))  # 0.527 at 4 cm along both axes, 5 cm sigma (0.5 cells)
    lidar, camera = ElevationMap(P), ElevationMap(P)
    lidar.integrate(pts, np.full(8, 1e-4), 0.0)
    camera.integrate(pts, np.full(8, 1e-4), 0.0, dense=True)
    assert at(lidar, 0, 0)[0] == pytest.approx(0.005, abs=1e-6)
    assert at(camera, 0, 0)[0] == pytest.approx(4 * 0.01 * k / (4 + 4 * k), abs=1e-6)  # 3.45 mm
    few = ElevationMap(P)
    few.integrate(pts[1:], np.full(7, 1e-4), 0.0, dense=True)  # 7 points: below the 8 the kernel needs
    assert at(few, 0, 0)[0] == pytest.approx(0.04 / 7, abs=1e-6)
    off = ElevationMap(P.model_copy(update={"centre_kernel_sigma_cells": 0.0}))
    off.integrate(pts, np.full(8, 1e-4), 0.0, dense=True)
    assert at(off, 0, 0)[0] == pytest.approx(0.005, abs=1e-6)


def test_a_cell_on_one_rough_surface_holds_its_mean_not_its_top() -> None:
    """A spread the tolerance explains (here +-1 cm) is one surface: the cell takes the mean."""
    m = ElevationMap(P)
    pts = np.array([[0, 0, 0.0]] * 10 + [[0, 0, 0.02]] * 10, np.float32)
    m.integrate(pts, np.full(20, 1e-4), 0.0)
    assert at(m, 0, 0)[0] == pytest.approx(0.01)


def test_integration_is_order_independent_within_a_scan() -> None:
    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(-0.9, 0.9, (500, 2)), rng.normal(0, 0.05, 500)].astype(np.float32)
    var = rng.uniform(1e-4, 1e-3, 500)
    a, b = ElevationMap(P), ElevationMap(P)
    a.integrate(pts, var, 0.0)
    perm = rng.permutation(500)
    b.integrate(pts[perm], var[perm], 0.0)
    assert np.allclose(a.h, b.h, equal_nan=True, atol=1e-6) and np.allclose(a.var, b.var, equal_nan=True)


def test_points_outside_the_map_are_ignored() -> None:
    m = ElevationMap(P)
    stats = m.integrate(one(5.0, 0.0, 1.0), np.array([1e-4]), 0.0)
    assert stats.cells == 0 and not np.isfinite(m.h).any()


def test_recentering_keeps_the_overlap_and_clears_what_enters() -> None:
    m = ElevationMap(P)
    m.integrate(one(0.5, 0.5, 0.3), np.array([1e-4]), 0.0)
    assert m.recenter((0.3, -0.2))
    assert at(m, 0.5, 0.5) == pytest.approx((0.3, 1e-4))  # same world point, new index
    assert m.geom.center_xy_m == pytest.approx((0.3, -0.2))
    assert not np.isfinite(m.h[:, :2]).any()  # the columns that entered at -y are unknown
    assert not m.recenter((0.31, -0.21))  # less than one cell: nothing moves


def lidar_ring(origin: np.ndarray, heights: dict[tuple[float, float], float]) -> np.ndarray:
    """Rays from ``origin`` to every cell centre of a 2 m square at ground level (a dense fan)."""
    g = np.arange(20) * 0.1 - 1.0  # the cell centres of a 2 m map at 0.1 m
    x, y = np.meshgrid(g, g, indexing="ij")
    z = np.zeros_like(x)
    for (cx, cy), h in heights.items():
        z[np.isclose(x, cx) & np.isclose(y, cy)] = h
    return np.c_[x.ravel(), y.ravel(), z.ravel()].astype(np.float32)


def test_a_ray_through_an_obstacle_clears_it_in_one_scan() -> None:
    p = ElevationParams(resolution_m=0.1, length_m=(2.0, 2.0), visibility_window_m=1.0)
    m = ElevationMap(p)
    origin = np.array([-1.0, 0.0, 0.8])
    pole = {(0.2, 0.0): 1.5}
    m.integrate(lidar_ring(origin, pole), np.full(400, 1e-4), 0.0)
    assert at(m, 0.2, 0.0)[0] == pytest.approx(1.5)
    # the pole is gone: the next scan's rays to the ground behind it pass through where it stood
    stats = m.integrate(lidar_ring(origin, {}), np.full(400, 1e-4), 1.0, ray_origin=origin)
    assert stats.cleared >= 1
    assert at(m, 0.2, 0.0)[0] == pytest.approx(0.0, abs=1e-6)
    assert np.nanmax(m.h) < 0.01  # and no ground cell was cleared and left unknown
    assert np.isfinite(m.h).sum() == 400


def test_ground_is_not_cleared_by_grazing_rays() -> None:
    m = ElevationMap(ElevationParams(resolution_m=0.1, length_m=(2.0, 2.0)))
    origin = np.array([0.0, 0.0, 0.8])
    scan = lidar_ring(origin, {})
    m.integrate(scan, np.full(400, 1e-4), 0.0, ray_origin=origin)
    stats = m.integrate(scan, np.full(400, 1e-4), 0.0, ray_origin=origin)
    assert stats.cleared == 0 and np.isfinite(m.h).sum() == 400


def test_lidar_variance_follows_the_ray_geometry() -> None:
    o = np.zeros(3)
    pts = np.array([[0, 0, -2.0], [10.0, 0, 0]])
    var = lidar_variance(pts, o, range_sigma_m=0.03, angular_sigma_rad=0.001)
    assert var[0] == pytest.approx(0.03**2)  # straight down: range noise is height noise
    assert var[1] == pytest.approx((10 * 0.001) ** 2)  # level: only the angular term


def test_stereo_variance_is_the_zed_formula_for_a_vertical_ray() -> None:
    o = np.array([0, 0, 2.0])
    var = stereo_variance(np.array([[0, 0, 0.0]]), o, np.array([2.0]), focal_px=500.0, baseline_m=0.12,
                          disparity_sigma_px=0.15)
    assert var[0] == pytest.approx((2.0**2 * 0.15 / (500 * 0.12)) ** 2, rel=1e-5)


def test_pose_variance_propagates_roll_and_pitch() -> None:
    cov = np.diag([0, 0, 1e-4, 1e-4, 4e-4, 0.0])
    var = pose_variance(np.array([[2.0, 3.0, 0.0]]), np.zeros(3), cov)
    # J = [0, 0, 1, dy=3, -dx=-2, 0]: 1e-4 + 9e-4 + 4 * 4e-4
    assert var[0] == pytest.approx(1e-4 + 9e-4 + 16e-4)
