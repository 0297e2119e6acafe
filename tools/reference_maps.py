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

#: elevation_mapping's variance growth when a point lands far below a cell [m^2].
MULTI_HEIGHT_NOISE_M2 = 4e-4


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
                self.var[ix, iy] = min(var + MULTI_HEIGHT_NOISE_M2, p.max_variance_m2)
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


class RunningMean:
    """The plain per-cell inverse-variance mean of every point seen, on a fixed grid over a whole area:
    the simplest mapper one could write (no gating, no top surface, no clearing), as a reference row.

    ``elevation_on(geom)`` cuts the cells of any grid on the same lattice (cell centres at ``k * res``)
    out of it, so a robot-centric map and the reference compare cell by cell.
    """

    def __init__(self, bounds_xy: tuple[float, float, float, float], resolution_m: float) -> None:
        x0, y0, x1, y1 = bounds_xy
        self.res = resolution_m
        self.i0 = math.floor(x0 / resolution_m) - 1  # lattice index of cell [0, 0]
        self.j0 = math.floor(y0 / resolution_m) - 1
        self.shape = (math.ceil(x1 / resolution_m) + 2 - self.i0, math.ceil(y1 / resolution_m) + 2 - self.j0)
        self.w = np.zeros(self.shape, np.float64)
        self.wz = np.zeros(self.shape, np.float64)

    def add(self, points: NDArray[np.floating], variances: NDArray[np.floating]) -> None:
        """Points (N, 3) [m] with height variances (N,) [m^2]; points outside the area are left out."""
        p = np.asarray(points, np.float64)
        i = np.floor(p[:, 0] / self.res + 0.5).astype(np.int64) - self.i0
        j = np.floor(p[:, 1] / self.res + 0.5).astype(np.int64) - self.j0
        ok = (i >= 0) & (i < self.shape[0]) & (j >= 0) & (j < self.shape[1])
        w = 1.0 / np.maximum(np.asarray(variances, np.float64)[ok], 1e-12)
        flat = i[ok] * self.shape[1] + j[ok]
        size = self.shape[0] * self.shape[1]
        self.w += np.bincount(flat, weights=w, minlength=size).reshape(self.shape)
        self.wz += np.bincount(flat, weights=w * p[ok, 2], minlength=size).reshape(self.shape)

    def elevation_on(self, geom: GridGeometry) -> NDArray[np.float32]:
        """The mean height of each cell of ``geom`` (NaN where no point fell or outside the area)."""
        if abs(geom.resolution_m - self.res) > 1e-9:
            raise ValueError(f"grid resolution {geom.resolution_m} differs from the reference's {self.res}")
        gi = round(geom.origin_xy_m[0] / self.res) - self.i0
        gj = round(geom.origin_xy_m[1] / self.res) - self.j0
        nx, ny = geom.shape
        out = np.full((nx, ny), np.nan, np.float32)
        a0, a1 = max(gi, 0), min(gi + nx, self.shape[0])
        b0, b1 = max(gj, 0), min(gj + ny, self.shape[1])
        if a0 >= a1 or b0 >= b1:
            return out
        w, wz = self.w[a0:a1, b0:b1], self.wz[a0:a1, b0:b1]
        with np.errstate(invalid="ignore", divide="ignore"):
            out[a0 - gi:a1 - gi, b0 - gj:b1 - gj] = np.where(w > 0, wz / w, np.nan)
        return out
