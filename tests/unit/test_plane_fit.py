"""Slope from a weighted plane fit over a neighbourhood (common/kernels/plane_fit.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.errors import GeometryMismatch, InvalidInput
from common.kernels.features import slope_deg
from common.kernels.plane_fit import slope_plane_deg

RES = 0.05


def plane(deg_x: float, deg_y: float = 0.0, n: int = 40) -> np.ndarray:
    ix, iy = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return (math.tan(math.radians(deg_x)) * ix * RES + math.tan(math.radians(deg_y)) * iy * RES).astype(np.float32)


@pytest.mark.parametrize(("dx", "dy"), [(30.0, 0.0), (0.0, 30.0), (10.0, 20.0), (0.0, 0.0)])
def test_a_plane_reads_its_slope_along_either_axis(dx: float, dy: float) -> None:
    want = math.degrees(math.atan(math.hypot(math.tan(math.radians(dx)), math.tan(math.radians(dy)))))
    s = slope_plane_deg(plane(dx, dy), RES, 2)
    np.testing.assert_allclose(s[2:-2, 2:-2], want, atol=1e-3)
    assert np.isfinite(s).all()  # the border windows are cut, not unknown


def test_the_fit_averages_noise_that_a_two_cell_difference_turns_into_degrees() -> None:
    rng = np.random.default_rng(0)
    z = plane(30.0) + rng.normal(0.0, 0.005, (40, 40)).astype(np.float32)  # 5 mm noise on 5 cm cells
    inner = (slice(3, -3), slice(3, -3))
    fit = float(np.median(np.abs(slope_plane_deg(z, RES, 3)[inner] - 30.0)))
    diff = float(np.median(np.abs(slope_deg(z, RES)[inner] - 30.0)))
    assert fit < 0.5 and fit < diff / 3, (fit, diff)


def test_variances_weigh_the_cells() -> None:
    z = plane(20.0)
    z[20, 20] += 0.5  # one wild height ...
    var = np.full(z.shape, 1e-4, np.float32)
    unweighted = slope_plane_deg(z, RES, 2)[19, 19]
    var[20, 20] = 1e4  # ... that its variance says not to trust
    weighted = slope_plane_deg(z, RES, 2, var)[19, 19]
    assert abs(weighted - 20.0) < 0.01 < abs(unweighted - 20.0)
    var[20, 20] = np.nan  # an unknown variance leaves the cell out
    assert abs(slope_plane_deg(z, RES, 2, var)[19, 19] - 20.0) < 0.01


def test_unknown_cells_and_thin_windows_are_nan() -> None:
    z = plane(15.0)
    z[5, 5] = np.nan
    s = slope_plane_deg(z, RES, 1)
    assert np.isnan(s[5, 5]) and np.isfinite(s[5, 6])
    line = np.full((20, 20), np.nan, np.float32)
    line[10, :] = 0.1 * np.arange(20, dtype=np.float32)  # one row: collinear, no plane
    assert np.isnan(slope_plane_deg(line, RES, 2)).all()
    few = np.full((20, 20), np.nan, np.float32)
    few[10, 10], few[10, 11], few[11, 10] = 0.0, 0.0, 0.0  # three heights: fewer than four
    assert np.isnan(slope_plane_deg(few, RES, 2)).all()


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(InvalidInput):
        slope_plane_deg(plane(5.0), RES, 0)
    with pytest.raises(InvalidInput):
        slope_plane_deg(plane(5.0), 0.0, 1)
    with pytest.raises(GeometryMismatch):
        slope_plane_deg(plane(5.0), RES, 1, np.ones((3, 3)))
    with pytest.raises(GeometryMismatch):
        slope_plane_deg(np.zeros(5), RES, 1)


def test_a_marker_moves_with_its_axis() -> None:
    """A ramp only in the +x half: the slope appears at those rows (axis 0 = +x), not those columns."""
    z = np.zeros((40, 40), np.float32)
    z[20:, :] = (np.arange(20) * RES * math.tan(math.radians(30.0)))[:, None]
    s = slope_plane_deg(z, RES, 2)
    assert s[30, 10] == pytest.approx(30.0, abs=0.01) and s[10, 30] == pytest.approx(0.0, abs=0.01)


def _kerb(height_m: float, n: int = 40, diagonal: bool = False) -> np.ndarray:
    ix, iy = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    top = (ix + iy >= n) if diagonal else (ix >= n // 2)
    return np.where(top, np.float32(height_m), np.float32(0.0)).astype(np.float32)


@pytest.mark.parametrize("diagonal", [False, True])
def test_edge_aware_cells_beside_a_step_take_the_slope_of_their_own_side(diagonal: bool) -> None:
    """A 15 cm kerb, straight or at 45 deg, with 3 mm noise: the centred 7 x 7 window spans the riser and
    reads tens of degrees on every cell within 3 cells of it; the best of the nine windows holding a
    cell lies on its side."""
    rng = np.random.default_rng(1)
    z = _kerb(0.15, diagonal=diagonal) + rng.normal(0.0, 0.003, (40, 40)).astype(np.float32)
    inner = (slice(3, -3), slice(3, -3))
    centred, aware = slope_plane_deg(z, RES, 3)[inner], slope_plane_deg(z, RES, 3, edge_aware=True)[inner]
    assert float(np.percentile(centred, 90)) > 20.0
    assert float(np.max(aware)) < 3.0 and float(np.median(aware)) < 0.7, (np.max(aware), np.median(aware))


@pytest.mark.parametrize(("dx", "dy"), [(30.0, 0.0), (10.0, 20.0), (0.0, 0.0)])
def test_edge_aware_a_plane_still_reads_its_slope(dx: float, dy: float) -> None:
    want = math.degrees(math.atan(math.hypot(math.tan(math.radians(dx)), math.tan(math.radians(dy)))))
    s = slope_plane_deg(plane(dx, dy), RES, 2, edge_aware=True)
    np.testing.assert_allclose(s, want, atol=1e-3)


def test_edge_aware_noise_on_a_slope_is_not_biased() -> None:
    """Picking the best-fitting window must not pick a slope: on a noisy 20 deg plane the median error
    stays within a tenth of a degree, as with the centred window."""
    rng = np.random.default_rng(2)
    z = plane(20.0, n=80) + rng.normal(0.0, 0.005, (80, 80)).astype(np.float32)
    inner = (slice(3, -3), slice(3, -3))
    err = slope_plane_deg(z, RES, 3, edge_aware=True)[inner] - 20.0
    assert abs(float(np.median(err))) < 0.1 and float(np.median(np.abs(err))) < 0.5, err


def test_edge_aware_residuals_hold_at_large_altitudes() -> None:
    """The residuals that pick the window cancel in their sums of squares: a kerb on a tilted plane at
    2000 m still reads the plane's slope on both sides of the kerb, as at 0 m."""
    z = _kerb(0.1) + plane(12.0, 4.0)
    want = math.degrees(math.atan(math.hypot(math.tan(math.radians(12.0)), math.tan(math.radians(4.0)))))
    for altitude in (0.0, 2000.0):
        s = slope_plane_deg(z + np.float32(altitude), RES, 3, edge_aware=True)
        np.testing.assert_allclose(s, want, atol=0.05, err_msg=f"at {altitude} m")


def test_edge_aware_holds_over_metres_of_relief() -> None:
    """A 10 cm kerb up a 25 deg hill 10 m long (4.7 m of relief), 3 mm noise: every cell reads the hill."""
    rng = np.random.default_rng(4)
    z = plane(25.0, n=200) + _kerb(0.1, n=200).T + rng.normal(0.0, 0.003, (200, 200)).astype(np.float32)
    err = np.abs(slope_plane_deg(z, RES, 3, edge_aware=True)[3:-3, 3:-3] - 25.0)
    assert float(err.max()) < 3.0 and float(np.median(err)) < 0.3, (err.max(), np.median(err))


def test_edge_aware_a_cell_whose_windows_are_all_too_thin_is_nan() -> None:
    z = np.full((20, 20), np.nan, np.float32)
    z[10, :] = 0.05 * np.arange(20, dtype=np.float32)  # one row: every window collinear
    z[2, 2] = 0.0  # an isolated cell: fewer than four heights in every window holding it
    s = slope_plane_deg(z, RES, 2, edge_aware=True)
    assert np.isnan(s).all()
