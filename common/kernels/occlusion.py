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
    o = np.asarray(origin, np.float32)
    v = np.asarray(points, np.float32) - o
    dist = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])
    slope = v[:, 2] / np.maximum(dist, np.float32(1e-3))
    n_bins = max(1, int(math.ceil(360.0 / bin_deg)))
    b = np.floor(np.arctan2(v[:, 1], v[:, 0]) * np.float32(n_bins / (2 * math.pi))).astype(np.int64) % n_bins
    j = (dist / step_m).astype(np.int64)
    n_dist = int(j.max()) + 2 if len(j) else 1
    table = np.full((n_dist, n_bins), -np.inf, np.float32)
    np.maximum.at(table, (j, b), slope)
    horizon = np.maximum.accumulate(table, axis=0)  # steepest slope at distance bins <= j
    before = np.vstack([np.full((1, n_bins), -np.inf, np.float32), horizon[:-1]])  # strictly nearer bins
    seen: NDArray[np.bool_] = slope >= before[j, b] - np.float32(tolerance)
    return seen
