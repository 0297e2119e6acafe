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
#: A window whose points are (nearly) collinear has no plane: ``det / (Sw^2 res^4)`` below this.
MIN_SPREAD = 1e-3


def _corr(a: NDArray[np.float32], kernel: NDArray[np.float32]) -> NDArray[np.float32]:
    """``sum over the window of kernel[i, j] * a[x + i - r, y + j - r]`` (zeros outside the grid)."""
    out: NDArray[np.float32] = np.asarray(cv2.filter2D(a, cv2.CV_32F, kernel, borderType=cv2.BORDER_CONSTANT),
                                          np.float32)
    return out


def slope_plane_deg(elevation: NDArray[np.floating], resolution_m: float, radius_cells: int,
                    variance: NDArray[np.floating] | None = None) -> Grid:
    """Slope [deg] of the weighted plane fitted over each cell's (2r+1)^2 window.

    :param elevation: heights [m], float (nx, ny), NaN = unknown.
    :param resolution_m: cell size [m], > 0.
    :param radius_cells: window half-size r [cells], >= 1.
    :param variance: height variance per cell [m^2], (nx, ny); weights ``1 / variance`` (NaN or <= 0: the
        cell is left out); None weighs every known cell the same.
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
    wz = w * zw
    # Window sums in each window's own coordinates (offsets -r..r cells from its centre): correlation
    # kernels, so the moments stay small and float32 loses nothing to cancellation.
    off = (np.arange(-r, r + 1, dtype=np.float32) * np.float32(resolution_m))
    kx = np.repeat(off[:, None], 2 * r + 1, axis=1)  # offset along axis 0 (x)
    ky = kx.T.copy()  # offset along axis 1 (y)
    box = np.ones_like(kx)
    sw, sx, sy = _corr(w, box), _corr(w, kx), _corr(w, ky)
    sxx, syy, sxy = _corr(w, kx * kx), _corr(w, ky * ky), _corr(w, kx * ky)
    sz, sxz, syz = _corr(wz, box), _corr(wz, kx), _corr(wz, ky)
    n = _corr(used.astype(np.float32), box)
    with np.errstate(divide="ignore", invalid="ignore"):
        cxx, cyy, cxy = sxx - sx * sx / sw, syy - sy * sy / sw, sxy - sx * sy / sw
        cxz, cyz = sxz - sx * sz / sw, syz - sy * sz / sw
        det = cxx * cyy - cxy * cxy
        b = (cyy * cxz - cxy * cyz) / det
        c = (cxx * cyz - cxy * cxz) / det
        spread = det / (sw * sw * np.float32(resolution_m**4))
        grad = np.sqrt(b * b + c * c)
    ok = known & (n >= MIN_PLANE_SAMPLES - 0.5) & (spread > MIN_SPREAD) & np.isfinite(grad)
    out = np.full(z.shape, np.nan, np.float32)
    out[ok] = np.degrees(np.arctan(grad[ok]))
    return out
