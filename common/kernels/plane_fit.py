"""Slope from a weighted least-squares plane over each cell's neighbourhood (after grid_map's normal
filters and elevation_mapping_cupy's traversability filter).

For every cell, the plane ``z = a + b dx + c dy`` is fitted to the known heights of the (2r+1) x (2r+1)
window around it, each weighted by ``1 / variance`` (or 1 without variances), and the slope is
``atan(sqrt(b^2 + c^2))``. Sparse rings of LiDAR returns on a slope, or millimetre noise between
neighbouring 5 cm cells, disturb a 2-cell difference far more than a fit over a wider window.

Window sums are box filters over the grid (no per-cell Python): with per-cell weights ``w``, positions
``x = ix res``, ``y = iy res`` and heights ``z``, the centred second moments of each window give the
normal equations ``[Sxx Sxy; Sxy Syy] [b c] = [Sxz Syz]``.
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


def _sum(a: NDArray[np.float64], size: int) -> NDArray[np.float64]:
    return np.asarray(cv2.boxFilter(a, cv2.CV_64F, (size, size), normalize=False,
                                    borderType=cv2.BORDER_CONSTANT), np.float64)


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
    z = np.asarray(elevation, np.float64)
    if z.ndim != 2 or min(z.shape) < 1:
        raise GeometryMismatch("elevation", "a 2-D (nx, ny) array, nx, ny >= 1", z.shape)
    if isinstance(radius_cells, bool) or int(radius_cells) != radius_cells or radius_cells < 1:
        raise InvalidInput("radius_cells", f"expected an integer >= 1, got {radius_cells!r}")
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise InvalidInput("resolution_m", f"expected a finite value > 0, got {resolution_m!r}")
    known = np.isfinite(z)
    if variance is None:
        w = known.astype(np.float64)
    else:
        v = np.asarray(variance, np.float64)
        if v.shape != z.shape:
            raise GeometryMismatch("variance", z.shape, v.shape)
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(known & (v > 0), 1.0 / v, 0.0)
        w[~np.isfinite(w)] = 0.0
    size = 2 * int(radius_cells) + 1
    nx, ny = z.shape
    # Positions relative to the grid's middle keep the sums small; only differences within a window matter.
    x = ((np.arange(nx, dtype=np.float64) - nx // 2) * resolution_m)[:, None] * np.ones((1, ny))
    y = np.ones((nx, 1)) * ((np.arange(ny, dtype=np.float64) - ny // 2) * resolution_m)[None, :]
    zw = np.where(w > 0, z, 0.0)
    if np.any(w > 0):  # a reference height out of the sums, as for roughness (large altitudes)
        zw = np.where(w > 0, zw - float(zw[w > 0].mean()), 0.0)
    sw, sx, sy = _sum(w, size), _sum(w * x, size), _sum(w * y, size)
    sxx, syy, sxy = _sum(w * x * x, size), _sum(w * y * y, size), _sum(w * x * y, size)
    sz, sxz, syz = _sum(w * zw, size), _sum(w * x * zw, size), _sum(w * y * zw, size)
    n = _sum(known.astype(np.float64) * (w > 0), size)
    with np.errstate(divide="ignore", invalid="ignore"):
        cxx, cyy, cxy = sxx - sx * sx / sw, syy - sy * sy / sw, sxy - sx * sy / sw
        cxz, cyz = sxz - sx * sz / sw, syz - sy * sz / sw
        det = cxx * cyy - cxy * cxy
        b = (cyy * cxz - cxy * cyz) / det
        c = (cxx * cyz - cxy * cxz) / det
        spread = det / (sw * sw * resolution_m**4)
        out = np.degrees(np.arctan(np.hypot(b, c))).astype(np.float32)
    ok = known & (n >= MIN_PLANE_SAMPLES - 0.5) & (spread > MIN_SPREAD) & np.isfinite(out)
    out[~ok] = np.nan
    return out
