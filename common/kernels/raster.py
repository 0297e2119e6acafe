"""Point-to-cell reduction: the vectorised first step of every height update."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.geometry import GridGeometry


class CellStats(NamedTuple):
    """Per-cell statistics of one batch of points, for the cells that received any.

    ``cells`` are flat indices ``ix * ny + iy``; the other arrays align with it.
    """

    cells: NDArray[np.int64]
    n_points: NDArray[np.int64]
    sum_z: NDArray[np.float64]
    sum_z2: NDArray[np.float64]
    max_z: NDArray[np.float64]


def cell_stats(points_odom: NDArray[np.floating], geom: GridGeometry) -> CellStats:
    """Reduce (N, 3) points [m, in the grid frame] to per-cell count, sum, sum of squares and max of z.

    Points outside the grid are ignored. Order-independent; no Python loop over points.
    """
    p = np.asarray(points_odom)
    ix, iy = geom.index_of(p[:, :2])
    inside = geom.contains(ix, iy)
    flat = ix[inside] * geom.shape[1] + iy[inside]
    z = p[inside, 2].astype(np.float64)
    cells, inv = np.unique(flat, return_inverse=True)
    n = len(cells)
    count = np.bincount(inv, minlength=n).astype(np.int64)
    sum_z = np.bincount(inv, weights=z, minlength=n).astype(np.float64)
    sum_z2 = np.bincount(inv, weights=z * z, minlength=n).astype(np.float64)
    max_z = np.full(n, -np.inf)
    np.maximum.at(max_z, inv, z)
    return CellStats(cells, count, sum_z, sum_z2, max_z)
