"""Builds the ground-truth rasters of the course (:mod:`services.sim.course`): heights, relief, classes,
camera albedo and the vehicle's ride surface. Pure numpy/OpenCV, deterministic from the seed.

Heights are ``relief + roughness * texture``: the relief is the lane height profiles (slopes, edges),
the discrete features (ruts, stones, tufts, the hole) and the obstacles; the texture is Gaussian-blurred
white noise of unit standard deviation, renormalised over every patch, so each patch's heights scatter
about its relief with exactly its nominal roughness.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from common.classes import TerrainClass
from common.errors import ConfigError
from common.geometry import GridGeometry
from services.sim import course as C

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]
#: Footprint of the vehicle over which the ride surface is averaged [m].
RIDE_FOOTPRINT_M = 0.5
#: Correlation length [m] of the coarse blotches in the camera albedo.
ALBEDO_BLOTCH_M = 0.06


@dataclass(frozen=True, eq=False)
class Terrain:
    """The static course on a grid (``geometry``, arrays indexed ``[ix, iy]``, float32 heights [m])."""

    geometry: GridGeometry
    height_m: F32
    relief_m: F32
    class_id: NDArray[np.uint8]
    albedo: NDArray[np.int8]
    ride_m: F32
    patches: tuple[C.Patch, ...]


class _Layers:
    """The rasters while they are being built."""

    def __init__(self, geometry: GridGeometry) -> None:
        self.x, self.y = geometry.cell_centers()
        shape = geometry.shape
        self.relief = np.zeros(shape, np.float64)
        self.cls = np.full(shape, np.uint8(C.LAWN_CLASS), np.uint8)
        self.rough = np.full(shape, C.LAWN_ROUGHNESS_M, np.float64)
        self.patches: list[tuple[C.Patch, Mask, Mask]] = []  # patch, its cells, its feature cells

    def rect_mask(self, r: C.Rect) -> Mask:
        return (self.x >= r.x0) & (self.x < r.x1) & (self.y >= r.y0) & (self.y < r.y1)


def _unit_noise(rng: np.random.Generator, shape: tuple[int, int], sigma_cells: float) -> F64:
    """White noise blurred with a Gaussian of ``sigma_cells``, scaled to zero mean and unit std."""
    white = rng.standard_normal(shape).astype(np.float32)
    if sigma_cells > 0.3:
        white = np.asarray(cv2.GaussianBlur(white, (0, 0), sigma_cells, borderType=cv2.BORDER_REFLECT), np.float32)
    out = white.astype(np.float64)
    out -= out.mean()
    out /= out.std()
    return out


def _smoothstep(a: F64) -> F64:
    a = np.clip(a, 0.0, 1.0)
    out: F64 = a * a * (3.0 - 2.0 * a)
    return out


_AXES = {"+x": (1.0, 0.0), "-x": (-1.0, 0.0), "+y": (0.0, 1.0), "-y": (0.0, -1.0)}


def _lane_frame(lane: C.Lane, L: _Layers) -> tuple[F64, F64]:
    """(u, v) of every cell: distance along the driving direction from the start, and to the left."""
    dx, dy = _AXES[lane.axis]
    px, py = L.x - lane.start_xy[0], L.y - lane.start_xy[1]
    return px * dx + py * dy, -px * dy + py * dx


def _lane_rect(lane: C.Lane, u0: float, u1: float) -> C.Rect:
    dx, dy = _AXES[lane.axis]
    sx, sy = lane.start_xy
    half = lane.width_m / 2
    xs = (sx + dx * u0 - dy * half, sx + dx * u1 + dy * half)
    ys = (sy + dy * u0 - dx * half, sy + dy * u1 + dx * half)
    return C.Rect(float(min(xs)), float(min(ys)), float(max(xs)), float(max(ys)))


def profile_knots(lane: C.Lane) -> tuple[F64, F64, F64, F64]:
    """Per segment: start u [m], start height [m], slope [m/m] and edge height [m] of a lane's profile.

    The last segment's slope is chosen so that the profile ends at height 0.
    """
    n = len(lane.segments)
    u0, z0, k, edge = (np.zeros(n) for _ in range(4))
    u, z = 0.0, 0.0
    for i, s in enumerate(lane.segments):
        u0[i], z0[i] = u, z
        k[i] = math.tan(math.radians(s.slope_deg))
        edge[i] = s.step_m if s.feature == "edge" else 0.0
        if i == n - 1:
            k[i] = -(z + edge[i]) / s.length_m
        u += s.length_m
        z += k[i] * s.length_m + edge[i]
    return u0, z0, k, edge


def _add_lane(lane: C.Lane, L: _Layers, rng: np.random.Generator, res: float) -> None:
    u, v = _lane_frame(lane, L)
    u0, z0, k, edge = profile_knots(lane)
    lengths = np.array([s.length_m for s in lane.segments])
    i = np.clip(np.searchsorted(u0, u, side="right") - 1, 0, len(u0) - 1)
    du = u - u0[i]
    z = z0[i] + k[i] * du + np.where(du >= C.EDGE_AT * lengths[i], edge[i], 0.0)
    half = lane.width_m / 2
    inside_u = (u >= 0.0) & (u < u0[-1] + lengths[-1])
    weight = np.where(inside_u, _smoothstep(1.0 - (np.abs(v) - half) / C.LANE_BLEND_M), 0.0)
    L.relief += z * weight
    on_lane = inside_u & (np.abs(v) <= half)
    L.cls[on_lane] = np.uint8(TerrainClass.ASPHALT_ROAD)
    L.rough[on_lane] = 0.003
    for s, a in zip(lane.segments, u0, strict=True):
        if s.patch is None:
            continue
        mask = on_lane & (u >= a) & (u < a + s.length_m)
        if s.feature == "edge":
            features = mask & (u - a >= C.EDGE_AT * s.length_m)
        else:
            features = _add_features(s, mask, v, L, rng, res)
        L.cls[mask] = np.uint8(s.cls)
        L.rough[mask] = s.roughness_m
        patch = C.Patch(s.patch, _lane_rect(lane, a, a + s.length_m), s.cls, s.step_m, s.roughness_m,
                        abs(s.slope_deg), s.feature, s.table8)
        L.patches.append((patch, mask, features))


def _add_features(s: C.Segment, mask: Mask, v: F64, L: _Layers, rng: np.random.Generator, res: float) -> Mask:
    """Add ruts (down) or stones/tufts (up) of ``s.step_m`` inside ``mask``; returns the cells changed."""
    features = np.zeros(mask.shape, bool)
    if s.feature == "ruts":
        for off in C.RUT_OFFSETS_M:
            features |= np.abs(v - off) <= C.RUT_WIDTH_M / 2
        features &= mask
        L.relief[features] -= s.step_m
    elif s.feature in ("stones", "tufts"):
        field = _unit_noise(rng, mask.shape, C.BLOB_CORRELATION_M / res)
        features = mask & (field > np.quantile(field[mask], 1.0 - C.BLOB_COVER))
        L.relief[features] += s.step_m
    return features


def _track_mask(L: _Layers) -> Mask:
    """Cells within TRACK_HALF_WIDTH_M of the route's centre line (a rounded rectangle)."""
    x0, y0, x1, y1 = C.ROUTE_RECT
    r = C.ROUTE_CORNER_RADIUS_M
    qx = np.abs(L.x - (x0 + x1) / 2) - ((x1 - x0) / 2 - r)
    qy = np.abs(L.y - (y0 + y1) / 2) - ((y1 - y0) / 2 - r)
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    sdf = outside + np.minimum(np.maximum(qx, qy), 0.0) - r
    track: Mask = np.abs(sdf) <= C.TRACK_HALF_WIDTH_M
    return track


def _add_hole(L: _Layers) -> None:
    h = C.HOLE
    mask = L.rect_mask(h.rect)
    L.relief[mask] -= h.step_m
    L.cls[mask] = np.uint8(h.cls)
    L.rough[mask] = h.roughness_m
    L.patches.append((h, mask, np.zeros(mask.shape, bool)))


def _obstacle_top(o: C.Obstacle, L: _Layers) -> tuple[Mask, F64]:
    """Footprint mask and height above the ground [m] of an obstacle's top."""
    dx, dy = L.x - o.center_xy[0], L.y - o.center_xy[1]
    if o.shape in ("box", "gable"):
        hx, hy = o.size_m[0] / 2, o.size_m[1] / 2
        mask = (np.abs(dx) <= hx) & (np.abs(dy) <= hy)
        top = np.full(dx.shape, o.height_m)
        if o.shape == "gable":
            top = top + o.ridge_m * (1.0 - np.abs(dy) / hy)
        return mask, top
    d = np.hypot(dx, dy) / o.size_m[0]
    mask = d <= 1.0
    if o.shape == "cylinder":
        return mask, np.full(dx.shape, o.height_m)
    return mask, o.height_m * np.sqrt(np.clip(1.0 - d * d, 0.0, 1.0))


def _add_obstacles(L: _Layers) -> None:
    """Stamp every obstacle onto the ground it stands on (the mean ground under it, obstacles excluded)."""
    bare = L.relief.copy()
    for o in C.OBSTACLES:
        mask, top = _obstacle_top(o, L)
        ground = float(np.mean(bare[mask]))
        L.relief[mask] = np.maximum(L.relief[mask], ground + top[mask])
        L.cls[mask] = np.uint8(o.cls)
        veg = o.cls == TerrainClass.VEGETATION
        L.rough[mask] = C.VEGETATION_ROUGHNESS_M if veg else C.OBSTACLE_ROUGHNESS_M


def _texture(L: _Layers, rng: np.random.Generator, res: float) -> F64:
    """Unit texture, renormalised in every patch to zero mean on its base and on its feature cells, and
    unit std on its base cells (the features get the same scale), so that the nominal values hold exactly."""
    tex = _unit_noise(rng, L.relief.shape, C.TEXTURE_CORRELATION_M / res)
    for _, mask, features in L.patches:
        base = mask & ~features
        scale = 1.0 / tex[base].std()
        for part in (base, features):
            if part.any():
                tex[part] = (tex[part] - tex[part].mean()) * scale
    return tex


def _albedo(rng: np.random.Generator, shape: tuple[int, int], res: float) -> NDArray[np.int8]:
    """Camera texture per cell in [-127, 127]: fine speckle plus coarse blotches."""
    fine = rng.uniform(-1.0, 1.0, shape)
    coarse = _unit_noise(rng, shape, ALBEDO_BLOTCH_M / res)
    mix = np.clip(0.5 * fine + 0.5 * np.tanh(coarse), -1.0, 1.0)
    return np.round(mix * 127).astype(np.int8)


def course_geometry(resolution_m: float,
                    extent: tuple[float, float, float, float] = C.COURSE) -> GridGeometry:
    """The grid over ``extent`` (x0, y0, x1, y1) [m] (default :data:`COURSE`, the first course's) with
    cells of ``resolution_m`` (which must divide it)."""
    x0, y0, x1, y1 = extent
    nx, ny = round((x1 - x0) / resolution_m), round((y1 - y0) / resolution_m)
    if abs(nx * resolution_m - (x1 - x0)) > 1e-6 or abs(ny * resolution_m - (y1 - y0)) > 1e-6:
        raise ConfigError(f"resolution {resolution_m} m does not divide the course {extent}")
    return GridGeometry(resolution_m, (nx, ny), (x0 + resolution_m / 2, y0 + resolution_m / 2))


def build_terrain(seed: int, resolution_m: float = 0.02) -> Terrain:
    """All ground-truth rasters of the course for ``seed`` at ``resolution_m`` [m/cell] (1-2 cm)."""
    if not 0.01 - 1e-9 <= resolution_m <= 0.02 + 1e-9:
        raise ConfigError(f"world resolution must be 0.01..0.02 m, got {resolution_m}")
    geom = course_geometry(resolution_m)
    rng_features, rng_texture, rng_albedo = np.random.default_rng([seed, 1]).spawn(3)
    L = _Layers(geom)
    track = _track_mask(L)
    L.cls[track] = np.uint8(TerrainClass.ASPHALT_ROAD)
    L.rough[track] = 0.003
    for lane in C.LANES:
        _add_lane(lane, L, rng_features, resolution_m)
    _add_hole(L)
    tex = _texture(L, rng_texture, resolution_m)
    ground = L.relief + L.rough * tex
    ride_cells = int(round(RIDE_FOOTPRINT_M / resolution_m)) | 1
    ride = cv2.blur(ground.astype(np.float32), (ride_cells, ride_cells), borderType=cv2.BORDER_REPLICATE)
    _add_obstacles(L)
    height = L.relief + L.rough * tex
    return Terrain(geom, height.astype(np.float32), L.relief.astype(np.float32), L.cls,
                   _albedo(rng_albedo, geom.shape, resolution_m), np.asarray(ride, np.float32),
                   tuple(p for p, _, _ in L.patches))
