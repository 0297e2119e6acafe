"""Straightforward reference mappers, for benchmarks and accuracy comparisons only.

- :class:`PointwiseMap`: the sequential per-point filter of elevation_mapping (one Python step per
  point: Mahalanobis gate, Kalman update), the behaviour the vectorised map reproduces per scan.
- :func:`mean_map`: the plain per-cell mean of all points, the naive baseline that smears edges.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from common.elevation import ElevationParams
from common.geometry import GridGeometry


class PointwiseMap:
    """Per-point sequential height filter (Fankhauser et al. 2018), written as a plain loop."""

    def __init__(self, params: ElevationParams) -> None:
        self.p = params
        self.geom = GridGeometry.centered((0.0, 0.0), params.length_m, params.resolution_m)
        self.h = np.full(self.geom.shape, np.nan)
        self.var = np.full(self.geom.shape, np.nan)

    def add(self, points: NDArray[np.floating], variances: NDArray[np.floating]) -> None:
        g, p = self.geom, self.p
        ox, oy = g.origin_xy_m
        nx, ny = g.shape
        for (x, y, z), v in zip(points.tolist(), variances.tolist(), strict=True):
            ix = math.floor((x - ox) / g.resolution_m + 0.5)
            iy = math.floor((y - oy) / g.resolution_m + 0.5)
            if not (0 <= ix < nx and 0 <= iy < ny):
                continue
            h, var = self.h[ix, iy], self.var[ix, iy]
            if math.isnan(h):
                self.h[ix, iy], self.var[ix, iy] = z, max(v, p.min_variance_m2)
                continue
            d = (z - h) / math.sqrt(var)
            if d > p.mahalanobis_threshold:
                self.h[ix, iy], self.var[ix, iy] = z, max(v, p.min_variance_m2)
            elif d < -p.mahalanobis_threshold:
                self.var[ix, iy] = min(var + p.multi_height_noise_m2, p.max_variance_m2)
            else:
                self.h[ix, iy] = (var * z + v * h) / (var + v)
                self.var[ix, iy] = min(max(var * v / (var + v), p.min_variance_m2), p.max_variance_m2)


def mean_map(points: NDArray[np.floating], geom: GridGeometry) -> NDArray[np.float32]:
    """Plain mean height of the points in each cell (NaN where none)."""
    ix, iy = geom.index_of(np.asarray(points)[:, :2])
    ok = geom.contains(ix, iy)
    flat = ix[ok] * geom.shape[1] + iy[ok]
    size = geom.shape[0] * geom.shape[1]
    n = np.bincount(flat, minlength=size)
    s = np.bincount(flat, weights=np.asarray(points)[ok, 2], minlength=size)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (s / n).reshape(geom.shape).astype(np.float32)
