"""Geometric feature kernels: slope, step, window step, roughness (common/kernels/features.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common import layers
from common.errors import GeometryMismatch, InvalidInput
from common.kernels import features as F

RES = 0.1


def plane(shape: tuple[int, int], dz_dx: float, dz_dy: float, z0: float = 0.0) -> np.ndarray:
    ix, iy = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
    return (z0 + dz_dx * ix * RES + dz_dy * iy * RES).astype(np.float32)


def test_plane_along_x_has_its_slope_everywhere() -> None:
    z = plane((20, 15), math.tan(math.radians(10.0)), 0.0)
    np.testing.assert_allclose(F.slope_deg(z, RES), 10.0, atol=1e-3)


def test_plane_along_y_has_its_slope_everywhere() -> None:
    z = plane((20, 15), 0.0, math.tan(math.radians(25.0)))
    np.testing.assert_allclose(F.slope_deg(z, RES), 25.0, atol=1e-3)


def test_slope_combines_both_gradient_components() -> None:
    z = plane((8, 9), 0.3, 0.4)  # |grad z| = 0.5
    np.testing.assert_allclose(F.slope_deg(z, RES), math.degrees(math.atan(0.5)), atol=1e-3)


def test_slope_uses_central_differences_inside_and_one_sided_at_the_border() -> None:
    # Along x: heights 0, 0.1, 0.3 at 1 m cells; constant along y.
    z = np.repeat(np.array([[0.0], [0.1], [0.3]], np.float32), 2, axis=1)
    s = F.slope_deg(z, 1.0)
    expected = [math.degrees(math.atan(g)) for g in (0.1, 0.15, 0.2)]
    np.testing.assert_allclose(s[:, 0], expected, atol=1e-4)
    np.testing.assert_allclose(s[:, 1], expected, atol=1e-4)


def test_unknown_cell_stays_nan_and_its_neighbours_keep_the_plane_slope() -> None:
    z = plane((10, 10), math.tan(math.radians(10.0)), 0.0)
    z[4, 5] = np.nan
    s = F.slope_deg(z, RES)
    assert np.isnan(s[4, 5])
    assert np.count_nonzero(np.isnan(s)) == 1
    for ij in ((3, 5), (5, 5), (4, 4), (4, 6)):
        assert s[ij] == pytest.approx(10.0, abs=1e-3)


def test_slope_is_nan_without_a_known_neighbour_along_an_axis() -> None:
    z = np.full((5, 6), np.nan, np.float32)
    z[2, :] = 1.0  # a line along y: no cell has a known x-neighbour
    z[0, 0] = 1.0  # a lone cell
    assert np.all(np.isnan(F.slope_deg(z, RES)))


def test_step_of_an_edge_is_its_height_at_the_edge_cells_and_zero_far_away() -> None:
    z = np.zeros((20, 8), np.float32)
    z[10:, :] = 0.15
    st = F.step_m(z)
    np.testing.assert_allclose(st[9], 0.15, atol=1e-6)
    np.testing.assert_allclose(st[10], 0.15, atol=1e-6)
    assert np.all(st[:9] == 0.0) and np.all(st[11:] == 0.0)


def test_step_takes_the_largest_difference_to_known_neighbours_only() -> None:
    z = np.array([[np.nan, 0.2, np.nan], [0.05, 0.0, np.nan], [np.nan, -0.1, np.nan]], np.float32)
    st = F.step_m(z)
    assert st[1, 1] == pytest.approx(0.2, abs=1e-6)
    assert st[0, 1] == pytest.approx(0.2, abs=1e-6)
    assert st[1, 0] == pytest.approx(0.05, abs=1e-6)
    assert np.isnan(st[0, 0]) and np.isnan(st[1, 2])  # unknown cells stay unknown


def test_step_is_nan_for_a_known_cell_without_known_neighbours() -> None:
    z = np.full((3, 3), np.nan, np.float32)
    z[1, 1] = 2.0
    assert np.all(np.isnan(F.step_m(z)))


def test_window_step_is_highest_minus_lowest_in_the_window() -> None:
    z = np.zeros((11, 11), np.float32)
    z[5, 5] = 0.2
    z[5, 6] = np.nan
    sw = F.step_window_m(z, 2)
    inside = np.zeros(z.shape, bool)
    inside[3:8, 3:8] = True
    inside[5, 6] = False
    np.testing.assert_allclose(sw[inside], 0.2, atol=1e-6)
    assert np.all(sw[~inside & ~np.isnan(z)] == 0.0)
    assert np.isnan(sw[5, 6])


def test_window_step_skips_unknown_heights_and_cuts_at_the_border() -> None:
    z = np.array([[0.0, np.nan, 0.5], [0.1, 0.3, np.nan]], np.float32)
    sw = F.step_window_m(z, 1)
    np.testing.assert_allclose(sw[0, 0], 0.3, atol=1e-6)
    np.testing.assert_allclose(sw[1, 1], 0.5, atol=1e-6)
    assert np.isnan(sw[0, 1]) and np.isnan(sw[1, 2])


def test_checkerboard_roughness_is_its_amplitude_where_signs_balance() -> None:
    a = 0.04
    ix, iy = np.indices((9, 9))
    z = np.where((ix + iy) % 2 == 0, a, -a).astype(np.float32)
    ro = F.roughness_m(z, 1)
    # Corner: 2x2 window, two of each sign -> std a. Edge: 2x3 window, three of each -> std a.
    assert ro[0, 0] == pytest.approx(a, rel=1e-5)
    assert ro[0, 4] == pytest.approx(a, rel=1e-5)
    # Inside: 3x3 window, five of one sign and four of the other: mean a/9, var a^2 (1 - 1/81).
    np.testing.assert_allclose(ro[1:-1, 1:-1], a * math.sqrt(80.0) / 9.0, rtol=1e-5)


def test_roughness_of_a_plane_is_the_spread_of_its_window() -> None:
    s = 0.02  # height change per cell along x
    z = plane((6, 6), s / RES, 0.0, z0=3.0)
    ro = F.roughness_m(z, 1)
    # A 3x3 window holds -s, 0, +s three times each about its mean: var = 2 s^2 / 3.
    np.testing.assert_allclose(ro[1:-1, 1:-1], s * math.sqrt(2.0 / 3.0), rtol=1e-4)


def test_roughness_is_exact_at_large_altitude() -> None:
    rng = np.random.default_rng(7)
    noise = rng.normal(0.0, 0.01, (30, 30))
    low = F.roughness_m((noise + 0.0).astype(np.float32), 2)
    high = F.roughness_m((noise + 2000.0).astype(np.float32), 2)
    # Only float32 storage of the heights differs (ulp(2000) ~ 1.2e-4 m), no cancellation on top of it.
    np.testing.assert_allclose(high, low, atol=1.5e-4)


def test_roughness_needs_three_known_heights_in_the_window() -> None:
    z = np.full((4, 4), np.nan, np.float32)
    z[0, 0], z[0, 1] = 0.0, 0.1
    assert np.all(np.isnan(F.roughness_m(z, 1)))
    z[1, 0] = 0.2
    ro = F.roughness_m(z, 1)
    assert ro[0, 0] == pytest.approx(np.std([0.0, 0.1, 0.2]), rel=1e-5)
    assert np.isnan(ro[2, 2])  # unknown cell


@pytest.mark.parametrize("r", [0, 1, 3])
def test_nan_only_input_gives_all_nan(r: int) -> None:
    z = np.full((7, 5), np.nan, np.float32)
    out = F.compute_features(z, RES, step_radius_cells=r, roughness_radius_cells=max(r, 1))
    assert set(out) == {layers.SLOPE_DEG, layers.STEP_M, layers.ROUGHNESS_M}
    for layer in out.values():
        assert layer.shape == z.shape and np.all(np.isnan(layer))


def brute_force(z: np.ndarray, r: int, res: float) -> tuple[np.ndarray, ...]:
    """Cell-by-cell reference implementation of the four features."""
    nx, ny = z.shape
    out = [np.full(z.shape, np.nan) for _ in range(4)]

    def get(i: int, j: int) -> float:
        return float(z[i, j]) if 0 <= i < nx and 0 <= j < ny else math.nan

    for i in range(nx):
        for j in range(ny):
            c = get(i, j)
            if math.isnan(c):
                continue
            grads = []
            for (fi, fj), (bi, bj) in (((i + 1, j), (i - 1, j)), ((i, j + 1), (i, j - 1))):
                f, b = get(fi, fj), get(bi, bj)
                if not math.isnan(f) and not math.isnan(b):
                    grads.append((f - b) / (2 * res))
                elif not math.isnan(f):
                    grads.append((f - c) / res)
                else:
                    grads.append((c - b) / res)
            out[0][i, j] = math.degrees(math.atan(math.hypot(*grads)))
            nb = [abs(v - c) for v in (get(i + 1, j), get(i - 1, j), get(i, j + 1), get(i, j - 1))
                  if not math.isnan(v)]
            out[1][i, j] = max(nb) if nb else math.nan
            w = z[max(i - r, 0) : i + r + 1, max(j - r, 0) : j + r + 1].astype(np.float64)
            w = w[~np.isnan(w)]
            out[2][i, j] = w.max() - w.min()
            out[3][i, j] = w.std() if w.size >= 3 else math.nan
    return tuple(out)


@pytest.mark.parametrize("block_cells", [F.BLOCK_CELLS, 40])
@pytest.mark.parametrize("shape", [(1, 1), (1, 6), (6, 1), (23, 17)])
def test_kernels_match_a_cell_by_cell_reference(shape: tuple[int, int], block_cells: int,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(F, "BLOCK_CELLS", block_cells)  # 40: many blocks of rows, halos exercised
    rng = np.random.default_rng(3)
    z = (rng.normal(0.0, 0.1, shape) + 5.0).astype(np.float32)
    z[rng.random(shape) < 0.3] = np.nan
    r = 2
    got = (F.slope_deg(z, RES), F.step_m(z), F.step_window_m(z, r), F.roughness_m(z, r))
    for name, g, ref, tol in zip(("slope", "step", "window step", "roughness"), got, brute_force(z, r, RES),
                                 (1e-3, 1e-6, 1e-6, 1e-6), strict=True):
        assert g.dtype == np.float32 and g.shape == shape and g.flags.c_contiguous, name
        assert np.array_equal(np.isnan(g), np.isnan(ref)), name
        np.testing.assert_allclose(g, ref, atol=tol, err_msg=name)


def test_kernels_leave_their_input_unchanged_and_return_new_arrays() -> None:
    rng = np.random.default_rng(5)
    z = rng.normal(0.0, 0.1, (12, 9)).astype(np.float32)
    z[3, 3] = np.nan
    before = z.copy()
    outs = [*F.compute_features(z, RES).values(), F.step_window_m(z, 1)]
    assert np.array_equal(z, before, equal_nan=True)
    assert not any(np.shares_memory(o, z) for o in outs)


def test_compute_features_selects_the_window_step() -> None:
    z = np.zeros((5, 5), np.float32)
    z[2, 2] = 0.3
    four = F.compute_features(z, RES)[layers.STEP_M]
    window = F.compute_features(z, RES, step_radius_cells=2)[layers.STEP_M]
    assert four[0, 0] == 0.0 and window[0, 0] == pytest.approx(0.3)


def test_bad_arguments_raise_typed_errors() -> None:
    z = np.zeros((3, 3), np.float32)
    with pytest.raises(GeometryMismatch):
        F.step_m(np.zeros(3, np.float32))
    with pytest.raises(InvalidInput):
        F.slope_deg(z, 0.0)
    with pytest.raises(InvalidInput):
        F.roughness_m(z, -1)
