"""Ray-based clearing: which map cells does a scan see through?

All rays of one scan share the sensor origin, so they are binned by azimuth and by the horizontal
distance at which they end. For a cell at horizontal distance d in azimuth bin b, the lowest ray of
that bin that ends beyond the cell passes over it at height ``o_z + k_min * d`` (k = the ray's slope
dz/dxy, k_min the smallest slope among the rays of bin b that end past d). A polar table of suffix
minima over distance makes every query a lookup: O(N + M + bins).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


def lowest_ray_height(origin: NDArray[np.floating], points: NDArray[np.floating], query_xy: NDArray[np.floating],
                      bin_deg: float = 0.5, beyond_m: float = 0.1, step_m: float = 0.05) -> NDArray[np.float32]:
    """Height [m] of the lowest ray (origin -> point) that passes over each query xy and ends at least
    ``beyond_m`` past it, within the query's azimuth bin (``bin_deg``); +inf where no ray passes.

    origin (3,), points (N, 3), query_xy (M, 2), one frame. Distances are binned by ``step_m``,
    conservatively: a ray counts for a query only if it surely ends ``beyond_m`` past it. Rays that
    end beyond the farthest query count as ending there.
    """
    o = np.asarray(origin, np.float32)
    q = np.asarray(query_xy, np.float32) - o[:2]
    q_dist = np.sqrt(q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1])
    out = np.full(len(q), np.inf, np.float32)
    if len(q) == 0 or len(points) == 0:
        return out
    v = np.asarray(points, np.float32) - o
    dist = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])
    ok = dist > beyond_m + step_m
    v, dist = v[ok], dist[ok]
    n_bins = max(1, int(math.ceil(360.0 / bin_deg)))
    n_dist = int(q_dist.max() / step_m) + 2
    ray_bin = _bin(v[:, 0], v[:, 1], n_bins)
    ray_end = np.minimum(((dist - beyond_m) / step_m).astype(np.int64), n_dist - 1)  # covers bins [0, end]
    table = np.full((n_dist, n_bins), np.inf, np.float32)
    np.minimum.at(table, (ray_end, ray_bin), v[:, 2] / dist)
    table = np.minimum.accumulate(table[::-1], axis=0)[::-1]  # min slope over the rays ending at >= j
    q_j = np.ceil(q_dist / step_m).astype(np.int64)
    k = table[q_j, _bin(q[:, 0], q[:, 1], n_bins)]
    seen = np.isfinite(k)
    out[seen] = o[2] + k[seen] * q_dist[seen]
    return out


def _bin(x: NDArray[np.float32], y: NDArray[np.float32], n_bins: int) -> NDArray[np.int64]:
    a = np.arctan2(y, x) * np.float32(n_bins / (2 * math.pi))
    return np.floor(a).astype(np.int64) % n_bins
