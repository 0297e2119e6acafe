"""Which surface points of a 2.5-D map can a camera see? A polar horizon test.

From the camera position, bin the surface points by azimuth and horizontal distance. Along each
azimuth the horizon is the steepest elevation slope (dz/dxy from the camera) of anything nearer; a
point below the horizon of the nearer points in its bin is hidden behind them.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


def visible_from(origin: NDArray[np.floating], points: NDArray[np.floating], bin_deg: float = 1.0,
                 step_m: float = 0.05, tolerance: float = 0.02) -> NDArray[np.bool_]:
    """Mask of the (N, 3) surface points [m] that are not hidden behind nearer points from ``origin``.

    ``tolerance`` [slope units, dz/dxy] keeps points just under the horizon visible (noisy ground).
    A point in the same distance bin as its occluder is not hidden by it.
    """
    xyz = np.ascontiguousarray(np.asarray(points, np.float32).T)
    return visible(origin, xyz, bin_deg, step_m, tolerance)


def visible(origin: NDArray[np.floating], xyz: NDArray[np.float32], bin_deg: float = 1.0,
            step_m: float = 0.05, tolerance: float = 0.02) -> NDArray[np.bool_]:
    """:func:`visible_from` for points given as rows ``xyz = (x, y, z)``, shape (3, N) float32."""
    o = np.asarray(origin, np.float32)
    vx, vy, vz = xyz[0] - o[0], xyz[1] - o[1], xyz[2] - o[2]
    dist = np.sqrt(vx * vx + vy * vy)
    slope = vz / np.maximum(dist, np.float32(1e-3))
    n_bins = max(1, int(math.ceil(360.0 / bin_deg)))
    b = np.floor(np.arctan2(vy, vx) * np.float32(n_bins / (2 * math.pi))).astype(np.intp) % n_bins
    j = (dist * np.float32(1.0 / step_m)).astype(np.intp)
    n_dist = int(j.max()) + 2 if len(j) else 1
    cell = j * n_bins + b
    table = np.full(n_dist * n_bins, -np.inf, np.float32)
    np.maximum.at(table, cell, slope)
    horizon = running_max(table.reshape(n_dist, n_bins))  # steepest slope at distance bins <= j
    # strictly nearer bins: the horizon one distance bin in
    before = np.concatenate([np.full(n_bins, -np.inf, np.float32), horizon[:-1].ravel()])
    seen: NDArray[np.bool_] = slope >= before[cell] - np.float32(tolerance)
    return seen


def running_max(table: NDArray[np.float32]) -> NDArray[np.float32]:
    """``np.maximum.accumulate(table, axis=0)`` as log2(rows) whole-array steps (Hillis-Steele scan).

    numpy's accumulate runs one element at a time; the scan's vectorised steps are about 3x faster on
    the (distance bins, azimuth bins) tables here.
    """
    h = table
    shift = 1
    while shift < h.shape[0]:
        nxt = h.copy()
        np.maximum(h[shift:], h[:-shift], out=nxt[shift:])
        h, shift = nxt, 2 * shift
    return h
