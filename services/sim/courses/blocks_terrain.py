"""Rasters of the ``blocks`` course (:mod:`services.sim.courses.blocks`): the same kind of
:class:`~services.sim.terrain.Terrain` as the first course's (heights, relief, classes, camera albedo,
ride surface, patches), so the world, the sensors and the harness use it unchanged.

Heights are ``relief + roughness * texture``: the relief is flat ground at z = 0 plus every feature's
flat-topped, vertical-walled blocks (and the planar slope faces); the texture is Gaussian-blurred white
noise, renormalised in every patch to zero mean on each of its levels (base and top of a kerb, every
stair level, grass and tufts) and to unit standard deviation on its first, so each patch realises its
nominal step, roughness and slope exactly. Each feature is drawn in a window of the grid around it.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from common.classes import TerrainClass
from common.errors import ConfigError
from common.geometry import GridGeometry
from services.sim import course as C
from services.sim.courses import blocks as B
from services.sim.terrain import RIDE_FOOTPRINT_M, Terrain, _albedo, _unit_noise, course_geometry

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]
Window = tuple[slice, slice]


def _window(geom: GridGeometry, r: C.Rect) -> Window:
    """Index slices of the cells whose centres may lie in ``r`` (one cell of margin)."""
    ox, oy = geom.origin_xy_m
    res = geom.resolution_m
    i0, i1 = math.floor((r.x0 - ox) / res) - 1, math.ceil((r.x1 - ox) / res) + 2
    j0, j1 = math.floor((r.y0 - oy) / res) - 1, math.ceil((r.y1 - oy) / res) + 2
    return slice(max(i0, 0), min(i1, geom.shape[0])), slice(max(j0, 0), min(j1, geom.shape[1]))


def _track(x: F64, y: F64) -> Mask:
    """Cells within TRACK_HALF_WIDTH_M of the lap's centre line (a rounded rectangle)."""
    x0, y0, x1, y1 = B.ROUTE_RECT
    r = B.CORNER_RADIUS_M
    qx = np.abs(x - (x0 + x1) / 2) - ((x1 - x0) / 2 - r)
    qy = np.abs(y - (y0 + y1) / 2) - ((y1 - y0) / 2 - r)
    sdf = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0)) + np.minimum(np.maximum(qx, qy), 0.0) - r
    out: Mask = np.abs(sdf) <= B.TRACK_HALF_WIDTH_M
    return out


def _draw(b: B.Block, a: F64, v: F64, rng: np.random.Generator, res: float) -> tuple[F64, Mask, list[Mask]]:
    """One feature in lane coordinates (``a`` along the leg from its footprint's start, ``v`` to the left):
    the relief it adds [m], the cells it covers (its class and roughness) and its levels (texture parts)."""
    if b.kind in ("kerb", "stairs"):
        inside = (a >= 0.0) & (a < b.length_m) & (np.abs(v) <= B.SLAB_HALF_M)
        if b.kind == "kerb":
            top = a >= b.edge_a(v)
            return np.where(inside & top, b.step_m, 0.0), inside & top, [~top, top]
        n, t = b.n_steps, B.TREAD_M
        down0 = (n - 1) * t + b.top_m
        level = np.zeros(a.shape, np.int64)
        for k in range(n):
            level += (a >= k * t) & inside
            level -= (a >= down0 + k * t) & inside
        return level * np.float64(b.step_m), inside, [level == k for k in range(n + 1)]
    if b.kind == "grass":
        inside = (a >= 0.0) & (a < b.length_m) & (np.abs(v) <= B.GRASS_HALF_M)
        field = _unit_noise(rng, a.shape, C.BLOB_CORRELATION_M / res)
        tufts = inside & (field > np.quantile(field[inside], 1.0 - C.BLOB_COVER))
        return np.where(tufts, b.step_m, 0.0), inside, [~tufts, tufts]
    w = b.sign * v - b.offset_m  # distance across from the near side
    along = (a >= 0.0) & (a < b.length_m)
    if b.kind == "hole":
        inside = along & (w >= 0.0) & (w < b.width_m)
        return np.where(inside, -b.step_m, 0.0), inside, [inside]
    grade = math.tan(math.radians(b.slope_deg))
    face = along & (w >= 0.0) & (w < b.width_m)
    crest = along & (w >= b.width_m) & (w < b.width_m + B.SLOPE_CREST_M)
    return np.where(face, grade * w, np.where(crest, grade * b.width_m, 0.0)), face | crest, [face]


def _normalise(tex: F64, parts: list[tuple[Window, list[Mask]]]) -> None:
    """Zero mean on every level of every patch, unit std on its first level (the others get its scale)."""
    for win, levels in parts:
        t = tex[win]
        scale = 1.0 / t[levels[0]].std()
        for m in levels:
            if m.any():
                t[m] = (t[m] - t[m].mean()) * scale


def build_blocks_terrain(seed: int, resolution_m: float = 0.02) -> Terrain:
    """All ground-truth rasters of the ``blocks`` course for ``seed`` at ``resolution_m`` [m/cell] (1-2 cm)."""
    if not 0.01 - 1e-9 <= resolution_m <= 0.02 + 1e-9:
        raise ConfigError(f"world resolution must be 0.01..0.02 m, got {resolution_m}")
    lay = B.layout(seed)
    geom = course_geometry(resolution_m, B.EXTENT)
    _, rng_features, rng_texture, rng_albedo = B.streams(seed)
    x, y = geom.cell_centers()
    relief = np.zeros(geom.shape, np.float64)
    cls = np.full(geom.shape, np.uint8(C.LAWN_CLASS), np.uint8)
    rough = np.full(geom.shape, B.LAWN_ROUGHNESS_M, np.float64)
    track = _track(x, y)
    cls[track], rough[track] = np.uint8(TerrainClass.ASPHALT_ROAD), B.TRACK_ROUGHNESS_M
    parts: list[tuple[Window, list[Mask]]] = []
    for b in lay.blocks:
        leg = lay.legs[b.leg]
        win = _window(geom, leg.rect(*b.lane_bounds()))
        xw, yw = x[win], y[win]
        u, v = leg.lane(xw, yw)
        dz, body, levels = _draw(b, u - b.u0_m, v, rng_features, resolution_m)
        relief[win] += dz
        cls[win][body], rough[win][body] = np.uint8(B.CLASSES[b.kind]), B.ROUGHNESS_M[b.kind]
        r = lay.patch(b).rect
        in_patch = (xw >= r.x0) & (xw < r.x1) & (yw >= r.y0) & (yw < r.y1)
        parts.append((win, [in_patch & m for m in levels]))
    tex = _unit_noise(rng_texture, geom.shape, C.TEXTURE_CORRELATION_M / resolution_m)
    _normalise(tex, parts)
    height = (relief + rough * tex).astype(np.float32)
    ride_cells = int(round(RIDE_FOOTPRINT_M / resolution_m)) | 1
    ride = cv2.blur(height, (ride_cells, ride_cells), borderType=cv2.BORDER_REPLICATE)
    return Terrain(geom, height, relief.astype(np.float32), cls, _albedo(rng_albedo, geom.shape, resolution_m),
                   np.asarray(ride, np.float32), lay.patches())
