"""The probabilistic robot-centric elevation map (after Fankhauser et al. 2018), vectorised per scan.

Per cell: height ``h`` and variance ``var`` (NaN = unknown). One scan is first reduced per cell to one
measurement ``(z, var_z)``:

- the inverse-variance mean ``m`` of the cell's points and their weighted spread ``s``;
- a cell whose spread the noise explains (``s^2 <= surface_sigmas^2 * sigma^2 + surface_tolerance_m^2``,
  ``sigma^2`` the points' harmonic-mean variance) holds one surface: ``z = m``, unbiased;
- a cell whose spread the noise does not explain holds two surfaces (an edge, an obstacle over the
  ground): the points within ``max(top_band_sigmas * sigma_i, surface_tolerance_m)`` of its highest
  point form its top, the rest its lower surface, and ``z`` is the mean of the one that covers the
  cell's centre, the surface whose points' centroid lies nearer to it (the top wins ties within
  ``centre_margin_cells``; ``centre_surface`` False: always the top). An edge is not averaged away, and
  the top of an edge that only reaches into a cell's far side (a riser's face, range noise along a
  grazing ray) is not taken as the height of the cell in front of it;
- a dense source (a camera's depth or stereo points) samples a cell over its whole area, and on textured
  or sloping ground the area's mean is not the height at the cell's centre, which is the cell's value
  (the features take differences of cell values; the truth samples centres): where one scan gives a cell
  at least ``centre_kernel_min_points`` points, each is weighted by a Gaussian of
  ``centre_kernel_sigma_cells`` about the centre (a kernel regression at the centre);
- ``var_z`` is honest: the larger of ``1 / sum(1/var_i)`` and the empirical ``s^2 / n`` (a noise model
  that is too optimistic does not make the map overconfident), scaled by ``n / min(n, k)`` for
  sensors whose points are not independent (``k`` independent points per cell: stereo depth pixels
  share their matching window).

Each source's point variances are scaled by a factor learnt from its normalised innovations (the median
of ``d^2`` over the cells a scan updates, against chi-square(1)), never below 1: a model that is too
optimistic is scaled up (while the robot drives, the motion update inflates the cells' variances and
hides most of it). Then, per cell, with ``d = (z - h) / sqrt(var + var_z + gate_floor_m^2)``:

- unknown cell: the cell takes the measurement;
- ``d > mahalanobis_threshold`` (a taller surface) or ``d < -mahalanobis_threshold`` (a lower one): a
  change is accepted only on consistent evidence, when ``reset_after_scans`` (taller: an obstacle
  appears within two scans) or ``lower_after_scans`` measurements in a row say so, and the cell then
  takes the latest; until then each such measurement leaves the height and adds
  ``multi_height_noise_m2`` to the variance, so a single outlier changes nothing but certainty;
- otherwise the 1-D Kalman update ``h = (var_z h + var z) / (var + var_z)``, ``var = var var_z / (var + var_z)``:
  repeated views of the same ground average down.

Variances are clamped to [min, max]; a cell past the maximum stays in the map at the maximum
(uncertain), it is not deleted. Before a LiDAR scan is fused, cells that its rays pass through
below their surface are cleared (moving obstacles vanish within one scan). The map moves with the
robot in whole cells, keeping the overlap.
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from common import layers as L
from common.geometry import GridGeometry, shifted
from common.kernels.visibility import lowest_ray_height

F32 = NDArray[np.float32]


class ElevationParams(BaseModel):
    """Map size and filter constants (units in the names); the one set of defaults (the mapper's
    settings nest this model)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    resolution_m: float = Field(0.05, gt=0.0, le=10.0, description="cell size [m]")
    length_m: tuple[float, float] = Field((10.0, 10.0), description="map size along x, y [m] (whole cells)")
    min_variance_m2: float = Field(1e-6, gt=0.0, description="variance clamp, lower [m^2]")
    max_variance_m2: float = Field(0.25, gt=0.0, le=1e4, description="variance clamp, upper [m^2]")
    mahalanobis_threshold: float = Field(2.5, gt=0.0, le=1e6, description="gate [sigma]")
    multi_height_noise_m2: float = Field(4e-4, ge=0.0, le=1e4,
                                         description="variance added per measurement beyond the gate that did not "
                                                     "(yet) change the cell [m^2]")
    top_band_sigmas: float = Field(5.0, gt=0.0, le=1e6,
                                   description="in a two-surface cell, points this many point-sigmas below its "
                                               "top are the lower surface")
    surface_sigmas: float = Field(3.0, gt=0.0, le=1e6,
                                  description="a cell's spread within this many point-sigmas is one surface")
    surface_tolerance_m: float = Field(0.02, ge=0.0, le=10.0,
                                       description="a cell's spread within this is one surface whatever the "
                                                   "noise model says [m]")
    gate_floor_m: float = Field(0.005, ge=0.0, le=10.0,
                                description="added in quadrature to the gate's sigma: the terrain's variation "
                                            "within a cell, which points landing elsewhere in it see [m]")
    centre_surface: bool = Field(True, description="a two-surface cell takes the surface over its centre (the "
                                                   "side of the edge it lies on); False: always its top")
    centre_margin_cells: float = Field(0.1, ge=0.0, le=1.0,
                                       description="the top keeps a two-surface cell unless the lower surface's "
                                                   "points are centred this much nearer to its centre [cells]")
    adapt_noise: bool = Field(True, description="scale each source's point variances up by its measured "
                                                "normalised innovations (never below the model; see the "
                                                "module doc for when it acts)")
    empirical_variance: bool = Field(True, description="a cell's measurement variance is at least its points' "
                                                       "spread / n (False: the noise model alone)")
    centre_kernel_sigma_cells: float = Field(
        0.5, ge=0.0, le=10.0, description="dense sources (camera depth, stereo): a cell's points weighted by a "
                                          "Gaussian of this sigma about its centre, so that the cell reads the "
                                          "height at its centre, not its area's mean [cells] (0: off)")
    centre_kernel_min_points: int = Field(
        8, ge=1, description="the centre kernel applies to a cell only when one scan gives it at least this many "
                             "points (fewer: weighting throws away the little there is)")
    reset_after_scans: int = Field(2, ge=1, le=127,
                                   description="measurements in a row that must see a taller surface before a "
                                               "cell takes it")
    lower_after_scans: int = Field(3, ge=1, le=127,
                                   description="measurements in a row that must see a lower surface before a "
                                               "cell takes it")
    visibility_margin_m: float = Field(0.1, gt=0.0, description="ray clearing: height above the ray [m]")
    visibility_bin_deg: float = Field(0.5, gt=0.0, le=45.0, description="ray clearing: azimuth bin [deg]")
    visibility_window_m: float = Field(2.0, gt=0.0, description="ray clearing: local-ground window [m]")
    visibility_max_rays: int = Field(100_000, ge=1, description="ray clearing: at most this many of a scan's rays "
                                                                "(every k-th; a VLP-16 turn has 28,800)")

    @model_validator(mode="after")
    def _consistent(self) -> ElevationParams:
        for length in self.length_m:
            cells = length / self.resolution_m
            if length <= 0 or abs(cells - round(cells)) > 1e-6:
                raise ValueError(f"length_m {length} must be a whole number of {self.resolution_m} m cells")
        if self.min_variance_m2 >= self.max_variance_m2:
            raise ValueError("min_variance_m2 must be below max_variance_m2")
        return self


#: Known cells a scan must update before its innovations re-scale its source's noise model.
MIN_NIS_CELLS = 20


class ScanStats(NamedTuple):
    """What one integration did."""

    cells: int
    reset: int
    below: int
    cleared: int


class ElevationMap:
    """Height, variance, point count, source bits and update time per cell of a moving grid."""

    def __init__(self, params: ElevationParams, center_xy_m: tuple[float, float] = (0.0, 0.0),
                 frame_id: str = "odom") -> None:
        self.params = params
        self.geom = GridGeometry.centered(center_xy_m, params.length_m, params.resolution_m, frame_id)
        n = self.geom.shape
        self.h = np.full(n, np.nan, np.float32)
        self.var = np.full(n, np.nan, np.float32)
        self.n_points = np.zeros(n, np.float32)
        self.sources = np.zeros(n, np.uint32)
        self.updated_s = np.full(n, np.nan, np.float64)
        self.run = np.zeros(n, np.int8)  # measurements in a row beyond the gate: +k above, -k below
        self.noise_scale: dict[int, float] = {}  # per source bit: measured / modelled point variance

    # --- motion ---------------------------------------------------------------------------------
    def recenter(self, center_xy_m: tuple[float, float]) -> bool:
        """Move the grid (whole cells) to be centred at ``center_xy_m``; cells that enter are unknown."""
        g = self.geom
        new = GridGeometry.centered(center_xy_m, g.length_m, g.resolution_m, g.frame_id)
        dx, dy = g.shift_cells(new)
        if dx == 0 and dy == 0:
            return False
        self.h, self.var = shifted(self.h, dx, dy), shifted(self.var, dx, dy)
        self.n_points = shifted(self.n_points, dx, dy, 0.0)
        self.sources = shifted(self.sources, dx, dy, 0)
        self.updated_s = shifted(self.updated_s, dx, dy)
        self.run = shifted(self.run, dx, dy, 0)
        self.geom = new
        return True

    def grow_variance(self, delta_m2: float) -> None:
        """Process update: every known cell becomes less certain by ``delta_m2`` (robot motion, time)."""
        if delta_m2 > 0:
            self.var = np.minimum(self.var + np.float32(delta_m2), np.float32(self.params.max_variance_m2))

    # --- measurement ----------------------------------------------------------------------------
    def integrate(self, points: NDArray[np.floating], variances: NDArray[np.floating], now_s: float,
                  source_bit: int = 0, ray_origin: NDArray[np.floating] | None = None,
                  independent_per_cell: int | None = None, dense: bool = False) -> ScanStats:
        """Fuse one scan: (N, 3) points [m, map frame] with per-point height variances [m^2].

        ``ray_origin`` (the sensor position) enables clearing along the scan's rays;
        ``independent_per_cell`` bounds how many of a cell's points count as independent (None: all);
        ``dense`` (a camera's depth or stereo) applies the centre kernel. Order-independent.
        """
        cleared = self.clear_seen_through(ray_origin, points) if ray_origin is not None else 0
        scale = self.noise_scale.get(source_bit, 1.0)
        cells, z, var_z, count = self.reduce_scan(points, variances if scale == 1.0 else np.asarray(variances) * scale,
                                                  independent_per_cell, dense)
        if len(cells) == 0:
            return ScanStats(0, 0, 0, cleared)
        reset, below, nis = self._fuse(cells, z, var_z)
        if self.params.adapt_noise and nis is not None:
            # median of a chi-square(1) is 0.455; a damped step in log scale, never below the model (the
            # motion update inflates the cells' variances, so small innovations do not mean a pessimistic model)
            self.noise_scale[source_bit] = float(np.clip(scale * (nis / 0.455) ** 0.5, 1.0, 1e3))
        self.n_points.ravel()[cells] += count
        self.sources.ravel()[cells] |= np.uint32(1 << source_bit)
        self.updated_s.ravel()[cells] = now_s
        return ScanStats(len(cells), reset, below, cleared)

    def reduce_scan(self, points: NDArray[np.floating], variances: NDArray[np.floating],
                    independent_per_cell: int | None = None,
                    dense: bool = False) -> tuple[NDArray[np.int64], F32, F32, F32]:
        """Per-cell measurement of one scan: (flat cell index, z, var_z, point count); see the module doc.
        ``dense``: weight the points of well-covered cells towards the cell's centre (:meth:`_centre_kernel`)."""
        prm = self.params
        size = self.geom.shape[0] * self.geom.shape[1]
        p = np.asarray(points, np.float32)
        flat = _flat_index(p, self.geom)  # points outside the grid go to the extra bin ``size``
        n = np.bincount(flat, minlength=size + 1)[:size]
        cells = np.flatnonzero(n)
        if len(cells) == 0:
            return cells, np.empty(0, np.float32), np.empty(0, np.float32), np.empty(0, np.float32)
        var = np.maximum(np.asarray(variances, np.float64), prm.min_variance_m2 * 1e-2)
        w = 1.0 / var
        if dense and prm.centre_kernel_sigma_cells > 0:
            w *= self._centre_kernel(p, flat, n)
        # heights about the scan's mean: the second moment in float64 then loses nothing to cancellation
        # (heights within +-100 m of it: below 1e-12 m^2)
        z_ref = float(p[:, 2].mean())
        z = p[:, 2].astype(np.float64) - z_ref
        W, m, s2 = _moments(flat, w, z, cells, size)
        nc = n[cells].astype(np.float64)
        sigma2 = nc / W  # harmonic mean of the points' variances
        two = s2 > prm.surface_sigmas ** 2 * sigma2 + prm.surface_tolerance_m ** 2
        if two.any():  # two surfaces: the same moments over the top band only
            two_of = np.zeros(size + 1, bool)
            two_of[cells[two]] = True
            sel = two_of[flat]
            f, zs, ws, vs = flat[sel], z[sel], w[sel], var[sel]
            zmax = np.full(size + 1, -np.inf)
            np.maximum.at(zmax, f, zs)
            top = zs >= zmax[f] - np.maximum(prm.top_band_sigmas * np.sqrt(vs), prm.surface_tolerance_m)
            ct = cells[two]
            band = top
            if prm.centre_surface:
                band = top ^ self._lower_at_centre(p[sel], f, top, ct, size)[f]
            W[two], m[two], s2[two] = _moments(f[band], ws[band], zs[band], ct, size)
            nc[two] = np.bincount(f[band], minlength=size + 1)[ct]
        var_z = np.maximum(1.0 / W, s2 / nc) if prm.empirical_variance else 1.0 / W
        if independent_per_cell is not None:
            var_z *= nc / np.minimum(nc, float(independent_per_cell))
        return cells, (m + z_ref).astype(np.float32), var_z.astype(np.float32), nc.astype(np.float32)

    def _from_centre(self, p: F32, f: NDArray[np.int64]) -> tuple[F32, F32]:
        """Each point's offset (dx, dy) [m] from the centre of its cell ``f`` (flat index, inside the grid)."""
        g = self.geom
        ny, res = g.shape[1], np.float32(g.resolution_m)
        dx = p[:, 0] - (np.float32(g.origin_xy_m[0]) + (f // ny).astype(np.float32) * res)
        dy = p[:, 1] - (np.float32(g.origin_xy_m[1]) + (f % ny).astype(np.float32) * res)
        return dx, dy

    def _centre_kernel(self, p: F32, flat: NDArray[np.int64], n: NDArray[np.int64]) -> NDArray[np.float64]:
        """Per point, ``exp(-d^2 / (2 (sigma res)^2))`` with ``d`` its distance from its cell's centre, where
        the scan gives the cell at least ``centre_kernel_min_points`` points (1 elsewhere, and outside the
        grid). A camera samples a cell over its whole area, and the area's mean is not the height at the
        centre (the cell's value, as the features and the truth read it) on textured or sloping ground: the
        kernel makes the cell's estimate a kernel regression at its centre."""
        inside = flat < n.size
        f = np.where(inside, flat, 0)
        dx, dy = self._from_centre(p, f)
        s2 = np.float32(2.0) * (np.float32(self.params.centre_kernel_sigma_cells * self.geom.resolution_m)) ** 2
        k = np.exp(-(dx * dx + dy * dy) / s2).astype(np.float64)
        return np.where(inside & (n[f] >= self.params.centre_kernel_min_points), k, 1.0)

    def _lower_at_centre(self, p: F32, f: NDArray[np.int64], top: NDArray[np.bool_], cells: NDArray[np.int64],
                         size: int) -> NDArray[np.bool_]:
        """Per flat cell (``size + 1``): True where the lower surface of a two-surface cell, not its top,
        covers the cell's centre. The centre goes with the surface whose points' centroid is nearer to
        it (for a straight edge across the cell, the side it lies on), the top winning ties within
        ``centre_margin_cells``: the top of an edge that only spills into a cell (range noise along a
        grazing ray puts points a cell short of the edge) is not taken as the cell's height."""
        res = self.geom.resolution_m
        dx, dy = self._from_centre(p, f)
        d2, k = {}, {}
        for name, sel in (("top", top), ("low", ~top)):
            k[name] = np.bincount(f[sel], minlength=size + 1)[cells].astype(np.float64)
            cx = np.bincount(f[sel], weights=dx[sel], minlength=size + 1)[cells] / np.maximum(k[name], 1)
            cy = np.bincount(f[sel], weights=dy[sel], minlength=size + 1)[cells] / np.maximum(k[name], 1)
            d2[name] = cx * cx + cy * cy
        margin2 = (self.params.centre_margin_cells * res) ** 2
        out = np.zeros(size + 1, bool)
        # a lower surface without points covers nothing (the top band can hold every point of a cell
        # whose points' deviations differ widely: the band is per point, the two-surface test per cell)
        out[cells] = (k["low"] > 0) & (d2["low"] + margin2 < d2["top"])
        return out

    def _fuse(self, cells: NDArray[np.int64], z: F32, var_z: F32) -> tuple[int, int, float | None]:
        """The gate and update per cell; (resets, cells seen lower, median squared innovation or None)."""
        p = self.params
        h, var, runs = self.h.ravel(), self.var.ravel(), self.run.ravel()
        h0, v0 = h[cells], var[cells]
        empty = np.isnan(h0)
        d = (z - h0) / np.sqrt(v0 + var_z + np.float32(p.gate_floor_m ** 2))
        higher = ~empty & (d > p.mahalanobis_threshold)
        lower = ~empty & (d < -p.mahalanobis_threshold)
        r0 = runs[cells].astype(np.int32)
        # measurements in a row beyond the gate on one side: +k above, -k below; any inlier ends a run
        run = np.where(higher, np.maximum(r0, 0) + 1, np.where(lower, np.minimum(r0, 0) - 1, 0))
        take = empty | (run >= p.reset_after_scans) | (-run >= p.lower_after_scans)
        wait = (higher | lower) & ~take  # one outlier changes nothing
        k_h = (var_z * h0 + v0 * z) / (v0 + var_z)
        k_v = v0 * var_z / (v0 + var_z)
        new_h = np.where(take, z, np.where(wait, h0, k_h))
        new_v = np.where(take, var_z, np.where(wait, v0 + p.multi_height_noise_m2, k_v))
        h[cells] = new_h
        var[cells] = np.clip(new_v, p.min_variance_m2, p.max_variance_m2)
        runs[cells] = np.where(take, 0, np.clip(run, -127, 127)).astype(np.int8)
        known = ~empty
        nis = float(np.median(d[known] ** 2)) if np.count_nonzero(known) >= MIN_NIS_CELLS else None
        return int(np.count_nonzero(take & ~empty)), int(np.count_nonzero(lower)), nis

    def clear_seen_through(self, origin: NDArray[np.floating], points: NDArray[np.floating]) -> int:
        """Clear the cells whose surface a ray of this scan passed clearly below; returns how many.

        Only cells standing above the lowest surface within ``visibility_window_m`` are candidates
        (obstacles, not the ground a ray grazes), which keeps the test cheap.
        """
        p = self.params
        low = _local_min(self.h, max(1, int(round(p.visibility_window_m / (2 * p.resolution_m)))))
        cand = np.flatnonzero((self.h - low > p.visibility_margin_m).ravel())
        if len(cand) == 0 or len(points) == 0:
            return 0
        x, y = self.geom.cell_centers()
        q = np.stack([x.ravel()[cand], y.ravel()[cand]], axis=1)
        pts = np.asarray(points)
        every = -(-len(pts) // p.visibility_max_rays)  # ceil: dense clouds are strided, not cut
        ray_z = lowest_ray_height(np.asarray(origin), pts[::every], q, p.visibility_bin_deg,
                                  beyond_m=2 * p.resolution_m, step_m=p.resolution_m)
        h = self.h.ravel()[cand]
        sigma = np.sqrt(self.var.ravel()[cand])
        gone = cand[h - np.maximum(3.0 * sigma, p.visibility_margin_m) > ray_z]
        for a, fill in ((self.h, np.nan), (self.var, np.nan), (self.n_points, 0.0), (self.sources, 0),
                        (self.updated_s, np.nan), (self.run, 0)):
            a.ravel()[gone] = fill
        return len(gone)

    # --- output ---------------------------------------------------------------------------------
    def layers(self, now_s: float) -> dict[str, F32]:
        """The map's base layers: elevation, variance, n_points, sources, age_s (NaN = unknown)."""
        known = np.isfinite(self.h)
        return {
            L.ELEVATION: self.h.copy(),
            L.VARIANCE: self.var.copy(),
            L.N_POINTS: np.where(known, self.n_points, np.nan).astype(np.float32),
            L.SOURCES: np.where(known, self.sources, np.nan).astype(np.float32),
            L.AGE_S: (now_s - self.updated_s).astype(np.float32),
        }


def _moments(flat: NDArray[np.int64], w: NDArray[np.float64], z: NDArray[np.float64], cells: NDArray[np.int64],
             size: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Per cell of ``cells``: the points' summed weight ``W``, weighted mean ``m`` and weighted spread
    ``s^2`` (population, >= 0), from three bincounts over the points' flat cell indices."""
    wz = w * z
    W = np.bincount(flat, weights=w, minlength=size + 1)[cells].astype(np.float64)
    m = np.bincount(flat, weights=wz, minlength=size + 1)[cells] / W
    s2 = np.maximum(np.bincount(flat, weights=wz * z, minlength=size + 1)[cells] / W - m * m, 0.0)
    return W, m, s2


def _local_min(h: F32, radius_cells: int) -> F32:
    """Lowest known height within a (2r+1)^2 window (unknown cells do not count; +inf if none)."""
    filled = np.where(np.isnan(h), np.float32(np.inf), h).astype(np.float32)
    kernel = np.ones((2 * radius_cells + 1, 2 * radius_cells + 1), np.uint8)
    return np.asarray(cv2.erode(filled, kernel, borderType=cv2.BORDER_REPLICATE), np.float32)


def _flat_index(p: F32, g: GridGeometry) -> NDArray[np.int64]:
    """Flat cell index ``ix * ny + iy`` of each point (nearest cell centre); ``nx * ny`` when outside."""
    nx, ny = g.shape
    inv = np.float32(1.0 / g.resolution_m)
    fx = (p[:, 0] - np.float32(g.origin_xy_m[0])) * inv + np.float32(0.5)
    fy = (p[:, 1] - np.float32(g.origin_xy_m[1])) * inv + np.float32(0.5)
    inside = (fx >= 0) & (fx < nx) & (fy >= 0) & (fy < ny)
    flat = fx.astype(np.int64) * ny + fy.astype(np.int64)  # truncation = floor where inside (fx >= 0)
    flat[~inside] = nx * ny
    return flat
