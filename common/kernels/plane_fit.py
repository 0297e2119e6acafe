"""Slope from a weighted least-squares plane over each cell's neighbourhood (after grid_map's normal
filters and elevation_mapping_cupy's traversability filter).

For every cell, the plane ``z = a + b dx + c dy`` is fitted to the known heights of the (2r+1) x (2r+1)
window around it, each weighted by ``1 / variance`` (or 1 without variances), and the slope is
``atan(sqrt(b^2 + c^2))``. Sparse rings of LiDAR returns on a slope, or millimetre noise between
neighbouring 5 cm cells, disturb a 2-cell difference far more than a fit over a wider window.

Window sums are correlations over the grid (no per-cell Python): with per-cell weights ``w``, each
window's cells at offsets ``(dx, dy)`` from its centre and heights ``z``, the centred second moments of
each window give the normal equations ``[Sxx Sxy; Sxy Syy] [b c] = [Sxz Syz]``. Offsets of at most
``r res`` keep the moments small, so the whole fit runs in float32.

Edge-aware (``edge_aware=True``): a centred window across a step fits a plane through the riser, so
every cell within ``r`` of a kerb reads tens of degrees, and a one-cell difference in where the map and
the truth put the edge becomes degrees of slope error. Instead, each cell takes the slope of the
best-fitting of the nine windows of the same size that hold it (centred, or ``r`` cells off along
either axis or both), the way a Kuwahara filter picks the most uniform neighbourhood: beside a step
that is the window on the cell's own side, so slope is the inclination of the surface a cell lies on
and the step is left to the step feature. "Best" is the least residual variance (unbiased for the
plane's three parameters, so a window with few cells is not preferred for fitting them by chance), and
an off-centre window must beat the centred one by :data:`OFF_CENTRE_FACTOR`: on smooth ground the nine
fit alike, and taking the luckiest would only add noise. On a plane every window agrees. The residuals
come from the same float32 moments (the heights about their mean): their rounding decides only between
windows that fit within a factor of :data:`OFF_CENTRE_FACTOR` of each other, which the handicap leaves
to the centred one.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from common.errors import GeometryMismatch, InvalidInput

Grid = NDArray[np.float32]
#: Fewest known heights in a window for a plane (three would define one; one more leaves a residual).
MIN_PLANE_SAMPLES = 4
#: An off-centre window must fit this many times better than the centred one to be taken (on smooth
#: ground the nine fit alike, and picking the luckiest of them only adds noise to the slope).
OFF_CENTRE_FACTOR = 2.0
#: A window whose points are (nearly) collinear has no plane: ``det / (Sw^2 res^4)`` below this.
MIN_SPREAD = 1e-3


def _corr(a: Grid, along_x: Grid, along_y: Grid) -> Grid:
    """``sum over the window of along_x[i] along_y[j] a[x + i - r, y + j - r]`` (zeros outside the grid):
    a separable correlation."""
    out: Grid = np.asarray(cv2.sepFilter2D(a, cv2.CV_32F, along_y, along_x, anchor=(-1, -1),
                                           borderType=cv2.BORDER_CONSTANT), np.float32)
    return out


def slope_plane_deg(elevation: NDArray[np.floating], resolution_m: float, radius_cells: int,
                    variance: NDArray[np.floating] | None = None, edge_aware: bool = False) -> Grid:
    """Slope [deg] of the weighted plane fitted over each cell's (2r+1)^2 window.

    :param elevation: heights [m], float (nx, ny), NaN = unknown.
    :param resolution_m: cell size [m], > 0.
    :param radius_cells: window half-size r [cells], >= 1.
    :param variance: height variance per cell [m^2], (nx, ny); weights ``1 / variance`` (NaN or <= 0: the
        cell is left out); None weighs every known cell the same.
    :param edge_aware: False: the window centred on the cell. True: of the windows of the same size that
        hold the cell, centred on it or ``r`` cells off along either axis or both (nine), the one whose
        plane fits its heights best (see the module doc), so that a cell next to a step takes the slope
        of its own side rather than one that spans the riser.
    :returns: float32 (nx, ny) in [0, 90); NaN where the cell is unknown, its window holds fewer than
        :data:`MIN_PLANE_SAMPLES` known heights, or they lie (nearly) on a line.
    :raises GeometryMismatch: a non-2-D elevation, or a variance of another shape.
    :raises InvalidInput: a radius below 1 or a resolution that is not a positive finite number.
    """
    z = np.asarray(elevation, np.float32)
    if z.ndim != 2 or min(z.shape) < 1:
        raise GeometryMismatch("elevation", "a 2-D (nx, ny) array, nx, ny >= 1", z.shape)
    if isinstance(radius_cells, bool) or int(radius_cells) != radius_cells or radius_cells < 1:
        raise InvalidInput("radius_cells", f"expected an integer >= 1, got {radius_cells!r}")
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise InvalidInput("resolution_m", f"expected a finite value > 0, got {resolution_m!r}")
    known = np.isfinite(z)
    if variance is None:
        w = known.astype(np.float32)
    else:
        v = np.asarray(variance, np.float32)
        if v.shape != z.shape:
            raise GeometryMismatch("variance", z.shape, v.shape)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            w = np.where(known & (v > 0), np.float32(1.0) / v, np.float32(0.0)).astype(np.float32)
        w[~np.isfinite(w)] = 0.0
    r = int(radius_cells)
    used = w > 0
    zw = np.zeros_like(z)
    if used.any():  # a reference height out of the sums, as for roughness (large altitudes)
        zw[used] = z[used] - np.float32(z[used].mean())
    grad, residual = _fit(zw, w, used, float(resolution_m), r, residual=edge_aware)
    if residual is not None:
        grad = _best_window(grad, residual, r)
    ok = known & np.isfinite(grad)
    out = np.full(z.shape, np.nan, np.float32)
    out[ok] = np.degrees(np.arctan(grad[ok]))
    return out


def _fit(zw: Grid, w: Grid, used: NDArray[np.bool_], res: float, r: int, residual: bool) -> tuple[Grid, Grid | None]:
    """The plane of every (2r+1)^2 window, indexed by the window's centre cell: its gradient norm (NaN
    where the window has no plane) and, with ``residual``, its residual variance [m^2] (+inf there)."""
    wz = w * zw
    # Window sums in each window's own coordinates (offsets -r..r cells from its centre): correlation
    # kernels, so the moments stay small.
    off = (np.arange(-r, r + 1) * res).astype(np.float32)  # offsets along either axis [m]
    one = np.ones_like(off)
    sw, sx, sy = _corr(w, one, one), _corr(w, off, one), _corr(w, one, off)
    sxx, syy, sxy = _corr(w, off * off, one), _corr(w, one, off * off), _corr(w, off, off)
    sz, sxz, syz = _corr(wz, one, one), _corr(wz, off, one), _corr(wz, one, off)
    n = _corr(used.astype(np.float32), one, one)
    with np.errstate(divide="ignore", invalid="ignore"):
        cxx, cyy, cxy = sxx - sx * sx / sw, syy - sy * sy / sw, sxy - sx * sy / sw
        cxz, cyz = sxz - sx * sz / sw, syz - sy * sz / sw
        det = cxx * cyy - cxy * cxy
        b = (cyy * cxz - cxy * cyz) / det
        c = (cxx * cyz - cxy * cxz) / det
        spread = det / (sw * sw * res**4)
        grad = np.sqrt(b * b + c * c)
        ok = (n >= MIN_PLANE_SAMPLES - 0.5) & (spread > MIN_SPREAD) & np.isfinite(grad)
        mse = None
        if residual:
            czz = _corr(wz * zw, one, one) - sz * sz / sw
            # the residual variance, unbiased for the plane's three parameters: a window with few cells
            # fits them closely by chance and is not preferred for it
            mse = np.maximum(czz - b * cxz - c * cyz, 0.0) / sw * n / np.maximum(n - 3.0, 0.5)
            mse = np.where(ok, mse, np.float32(np.inf)).astype(np.float32)
    return np.where(ok, grad, np.float32(np.nan)).astype(np.float32), mse


def _best_window(grad_c: Grid, residual: Grid, r: int) -> Grid:
    """Per cell, the gradient of the best-fitting valid window among the nine that hold it (offsets
    -r, 0, r along each axis; the off-centre ones handicapped by :data:`OFF_CENTRE_FACTOR`); NaN where
    none is valid. Ties go to the centred window."""
    nx, ny = grad_c.shape
    pad = ((r, r), (r, r))
    mse = np.pad(residual, pad, constant_values=np.inf)
    grad = np.pad(grad_c, pad, constant_values=np.nan)
    best_mse = mse[r:r + nx, r:r + ny].copy()
    best: Grid = grad[r:r + nx, r:r + ny].copy()
    for di in (-r, 0, r):
        for dj in (-r, 0, r):
            if di == 0 and dj == 0:
                continue
            m = mse[r + di:r + di + nx, r + dj:r + dj + ny] * np.float32(OFF_CENTRE_FACTOR)
            better = m < best_mse
            np.copyto(best_mse, m, where=better)
            np.copyto(best, grad[r + di:r + di + nx, r + dj:r + dj + ny], where=better)
    return best
