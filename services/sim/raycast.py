"""Ray casting against a 2.5-D heightfield of flat-topped cells, vectorised over rays. Pure numpy.

Method (a horizon search per azimuth): rays are grouped by azimuth into bins of ``az_bin_rad``. For each
bin the heightfield is sampled along the horizontal half-line from the origin at radii ``r_j`` (cell-size
steps near the origin, a growing step far away: :func:`radii`), giving ``s_j = (h_j - z0) / r_j``, the
tangent of the elevation at which each sample is seen. A ray whose elevation tangent is ``q`` first meets
the terrain at the first sample where the running maximum of ``s`` reaches ``q``: one cumulative maximum
per bin and one ``searchsorted`` for all rays. The bracket found is then refined along the ray's exact
direction by bisection against the nearest-cell heights, and a last step solves the crossing of the
cell's flat top exactly, so the range to flat ground is exact and a hit on a vertical face is found to
within a few millimetres. Beyond the last radius the world is the plane z = 0.

Limits (documented in docs/simulator.md): a ray is searched along its bin's azimuth, at most half a bin
off its own, so silhouettes may shift by ``r * az_bin_rad / 2``; features narrower than the radial step
(2 cm near, ``growth * r`` far) can be stepped over by the search.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.errors import InvalidInput
from common.geometry import GridGeometry

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
#: Default bisection steps on each bracket: 2 cm near / 2^4 = 1.3 mm, 24 cm at 24 m / 2^4 = 15 mm; flat tops
#: are then solved exactly, so this bounds the error on vertical faces only.
BISECT_STEPS = 4
#: Offset between bins in the flattened profile; larger than any |s| (|h - z0| / r_min).
_ROW_OFFSET = 1.0e4


# (N, 3) x (3, 3) products go through einsum's own loops, not BLAS: on a busy 2-core host the OpenBLAS
# thread pool made a camera frame 3-5 times slower than single-threaded code.
def rotate(v: NDArray[np.floating], R: NDArray[np.floating]) -> NDArray[np.floating]:
    """``v @ R.T`` for (N, 3) vectors and a (3, 3) rotation, in the dtype of ``v``."""
    out: NDArray[np.floating] = np.einsum("ij,kj->ik", v, np.asarray(R, v.dtype))
    return out


def radii(r_min_m: float, r_max_m: float, step_m: float, growth: float) -> F32:
    """Sample radii [m]: from ``r_min_m`` in steps of ``max(step_m, growth * r)`` up to ``r_max_m``."""
    if not (0 < r_min_m < r_max_m and step_m > 0 and growth >= 0):
        raise InvalidInput("radii", f"need 0 < r_min < r_max, step > 0, growth >= 0; got "
                           f"{r_min_m}, {r_max_m}, {step_m}, {growth}")
    knee = step_m / growth if growth > 0 else r_max_m
    near = np.arange(r_min_m, min(knee, r_max_m), step_m)
    start = float(near[-1]) + step_m if len(near) else r_min_m
    n_far = int(math.ceil(math.log(r_max_m / start) / math.log1p(growth))) + 1 if start < r_max_m else 0
    far = start * (1.0 + growth) ** np.arange(n_far)
    return np.concatenate([near, far[far <= r_max_m * (1 + growth)]]).astype(np.float32)


@dataclass(eq=False)
class Field:
    """A heightfield padded by one ring of cells: ``height`` [m] (nx + 2, ny + 2) float32 and ``classes``
    uint8, cell ``[i + 1, j + 1]`` holding grid cell ``[i, j]`` of ``geometry``; the ring is ground at
    z = 0 standing for everything outside. ``z_min``/``z_max`` bound every height [m]. The arrays may be
    changed in place between casts (a moving obstacle) as long as the bounds hold."""

    height: F32
    classes: NDArray[np.uint8]
    geometry: GridGeometry
    z_min: float
    z_max: float

    @classmethod
    def padded(cls, height: F32, classes: NDArray[np.uint8], geometry: GridGeometry, outside_class: int,
               headroom_m: float = 2.0) -> Field:
        """Pad ``height``/``classes`` (nx, ny); ``headroom_m`` above the highest cell allows for things
        stamped in later (a walking person)."""
        h = np.zeros((height.shape[0] + 2, height.shape[1] + 2), np.float32)
        h[1:-1, 1:-1] = height
        c = np.full(h.shape, outside_class, np.uint8)
        c[1:-1, 1:-1] = classes
        return cls(h, c, geometry, min(0.0, float(height.min())), max(0.0, float(height.max())) + headroom_m)


class Hits(NamedTuple):
    """Per ray: ``t`` range along the unit direction [m] float32 (NaN = no hit within range), ``cell`` flat
    index of the padded cell hit (-1 = none), ``face`` True where the ray hit a vertical face."""

    t: F32
    cell: NDArray[np.intp]
    face: NDArray[np.bool_]


class _Rays:
    """Rays as float32 component arrays, and the origin in cell units (x, y) and metres (z)."""

    def __init__(self, field: Field, origin: F64, d: NDArray[np.floating]) -> None:
        g = field.geometry
        inv = 1.0 / g.resolution_m
        self.fx0 = np.float32((origin[0] - g.origin_xy_m[0]) * inv + 1.5)
        self.fy0 = np.float32((origin[1] - g.origin_xy_m[1]) * inv + 1.5)
        self.z0 = np.float32(origin[2])
        t = np.ascontiguousarray(np.asarray(d, np.float32).T)
        self.dx, self.dy, self.dz = t[0], t[1], t[2]
        self.inv = np.float32(inv)

    def cells(self, field: Field, t: F32, idx: NDArray[np.intp] | slice = slice(None)) -> NDArray[np.int32]:
        """Flat padded cell index at range ``t`` along rays ``idx``."""
        nx, ny = field.geometry.shape
        ix = np.clip(self.dx[idx] * self.inv * t + self.fx0, 0.0, nx + 1.0).astype(np.int32)
        iy = np.clip(self.dy[idx] * self.inv * t + self.fy0, 0.0, ny + 1.0).astype(np.int32)
        ix *= ny + 2
        ix += iy
        out: NDArray[np.int32] = ix
        return out


def _profile(field: Field, rays: _Rays, bin_az: F64, r: F32) -> F64:
    """Running maximum of ``(h - z0) / r`` along every bin, flattened with bin ``b`` offset by
    ``b * _ROW_OFFSET`` so that one sorted array serves every bin."""
    nx, ny = field.geometry.shape
    r_cells = r * rays.inv
    ix = np.cos(bin_az).astype(np.float32)[:, None] * r_cells[None, :]
    ix += rays.fx0
    np.clip(ix, 0.0, nx + 1.0, out=ix)
    iy = np.sin(bin_az).astype(np.float32)[:, None] * r_cells[None, :]
    iy += rays.fy0
    np.clip(iy, 0.0, ny + 1.0, out=iy)
    flat = ix.astype(np.int32)
    flat *= ny + 2
    flat += iy.astype(np.int32)
    s = np.take(field.height.ravel(), flat)
    s -= rays.z0
    s *= (1.0 / r)[None, :]
    np.maximum.accumulate(s, axis=1, out=s)
    out = s.astype(np.float64)
    out += (np.arange(len(bin_az)) * _ROW_OFFSET)[:, None]
    return out.ravel()


def _brackets(field: Field, rays: _Rays, r: F32, az_bin_rad: float,
              az_ref_rad: float) -> tuple[NDArray[np.intp], F32, F32]:
    """Per ray: the index of the first profile sample that reaches it (``len(r)`` = none) and its
    bracket [t_lo, t_hi] [m] (above the terrain at t_lo, below at t_hi)."""
    hxy = np.maximum(np.hypot(rays.dx, rays.dy), np.float32(1e-9))  # a vertical ray has no azimuth: any bin
    az = np.arctan2(rays.dy, rays.dx).astype(np.float64)
    k = np.rint(np.remainder(az - (az_ref_rad - math.pi), 2 * math.pi) * (1.0 / az_bin_rad)).astype(np.intp)
    k_min = int(k.min()) if len(k) else 0
    n_bins = int(k.max()) - k_min + 1 if len(k) else 1
    bin_az: F64 = az_ref_rad - math.pi + (k_min + np.arange(n_bins, dtype=np.float64)) * az_bin_rad
    S = _profile(field, rays, bin_az, r)
    row = k - k_min
    n_r = len(r)
    with np.errstate(divide="ignore", invalid="ignore"):
        key = np.clip(rays.dz / hxy, -0.4 * _ROW_OFFSET, 0.4 * _ROW_OFFSET).astype(np.float64)
    key += row * _ROW_OFFSET
    # A ray steeper upwards than everything its bin sees hits nothing there: no search needed.
    j = np.full(len(k), n_r, np.intp)
    reach = np.flatnonzero(key <= S[(row + 1) * n_r - 1])
    j[reach] = np.searchsorted(S, key[reach], side="left") - row[reach] * n_r
    jj = np.minimum(j, n_r - 1)
    r_lo = np.concatenate([np.zeros(1, np.float32), r[:-1]])
    with np.errstate(divide="ignore"):
        inv_h = np.float32(1.0) / hxy
        # between these ranges the ray is within the field's height bounds
        inv_dz = np.float32(-1.0) / np.minimum(rays.dz, np.float32(-1e-12))
        t_lo = np.maximum(r_lo[jj] * inv_h, (rays.z0 - np.float32(field.z_max)) * inv_dz)
        t_hi = np.minimum(r[jj] * inv_h, (rays.z0 - np.float32(field.z_min)) * inv_dz)
    return j, t_lo, t_hi


def _refine(field: Field, rays: _Rays, idx: NDArray[np.intp], lo: F32, hi: F32,
            steps: int) -> tuple[F32, NDArray[np.int32], NDArray[np.bool_]]:
    """Bisect the brackets of rays ``idx``, then solve the flat top of the cell hit exactly."""
    h = field.height.ravel()
    dz = rays.dz[idx]
    for _ in range(steps):
        mid = lo + hi
        mid *= np.float32(0.5)
        below = dz * mid + rays.z0 <= h[rays.cells(field, mid, idx)]
        hi = np.where(below, mid, hi)
        lo = np.where(below, lo, mid)
    cell = rays.cells(field, hi, idx)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_top = (h[cell] - rays.z0) / dz
    eps = np.float32(1e-6)
    top = (t_top >= lo - eps) & (t_top <= hi + eps)
    return np.where(top, t_top, hi), cell, ~top


def cast(field: Field, origin: NDArray[np.floating], directions: NDArray[np.floating], r: F32,
         az_bin_rad: float, max_range_m: float, az_ref_rad: float = 0.0, bisect_steps: int = BISECT_STEPS) -> Hits:
    """First hits of rays from one origin with the heightfield.

    :param origin: (3,) ray origin [m] in the field's frame, above the terrain.
    :param directions: (N, 3) unit directions (the range is measured along them).
    :param r: sample radii from :func:`radii` [m]; the profile ends at ``r[-1]``.
    :param az_bin_rad: azimuth bin width [rad]; bins are centred on ``az_ref_rad + k * az_bin_rad``.
    :param max_range_m: hits beyond this range [m] are misses.
    :param bisect_steps: halvings of each bracket before the exact flat-top solve.
    :raises InvalidInput: on a bad origin or directions shape.
    """
    o = np.asarray(origin, np.float64)
    d = np.asarray(directions)
    if o.shape != (3,) or d.ndim != 2 or d.shape[1] != 3:
        raise InvalidInput("rays", f"origin {o.shape} and directions {d.shape}, expected (3,) and (N, 3)", "shape")
    rays = _Rays(field, o, d)
    j, lo, hi = _brackets(field, rays, r, az_bin_rad, az_ref_rad)
    t = np.full(len(j), np.nan, np.float32)
    cell = np.full(len(j), -1, np.intp)
    face = np.zeros(len(j), bool)
    found = np.flatnonzero(j < len(r))
    t[found], cell[found], face[found] = _refine(field, rays, found, lo[found], hi[found], bisect_steps)
    # No terrain within the profile: downward rays meet the plane z = 0 outside it.
    plane = np.flatnonzero((j >= len(r)) & (rays.dz < 0))
    t_plane = rays.z0 / -rays.dz[plane]
    t[plane] = t_plane
    cell[plane] = rays.cells(field, t_plane, plane)
    miss = ~(t <= max_range_m)
    t[miss] = np.nan
    cell[miss] = -1
    face[miss] = False
    return Hits(t, cell, face)
