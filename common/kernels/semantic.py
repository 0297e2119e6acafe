"""Labelling map cells from semantic images (pinhole projection of each cell's surface point)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.classes import UNKNOWN
from common.geometry import GridGeometry, check_rigid
from common.kernels.occlusion import visible_from
from common.kernels.projection import MIN_DEPTH_M, project


class CellLabels(NamedTuple):
    """Class id per cell (float32, NaN where the image says nothing) and its confidence."""

    class_id: NDArray[np.float32]
    confidence: NDArray[np.float32]


class Surface(NamedTuple):
    """The known cells of an elevation layer as 3-D points, computed once for every camera."""

    flat: NDArray[np.int64]
    points: NDArray[np.float32]
    geom: GridGeometry


def surface(elevation: NDArray[np.float32], geom: GridGeometry) -> Surface:
    """Cell centres with their elevation, for the cells whose elevation is known."""
    flat = np.flatnonzero(np.isfinite(elevation).ravel())
    x, y = geom.cell_centers()
    pts = np.stack([x.ravel()[flat], y.ravel()[flat], elevation.ravel()[flat]], axis=1).astype(np.float32)
    return Surface(flat, pts, geom)


def label_cells(elevation: NDArray[np.float32], geom: GridGeometry, classes: NDArray[np.uint8],
                confidence: NDArray[np.float32] | None, K: NDArray[np.float64], dist: NDArray[np.float64],
                T_odom_camera: NDArray[np.float64]) -> CellLabels:
    """Project every known cell (x, y, elevation) into the image and read its class (see :func:`label`)."""
    check_rigid(T_odom_camera, "T_odom_camera")
    return label(surface(elevation, geom), classes, confidence, K, dist, T_odom_camera)


def label(s: Surface, classes: NDArray[np.uint8], confidence: NDArray[np.float32] | None,
          K: NDArray[np.float64], dist: NDArray[np.float64], T_odom_camera: NDArray[np.float64]) -> CellLabels:
    """Class and confidence per cell from one image.

    Cells behind the camera, outside the image, hidden from the camera behind nearer terrain or an
    obstacle (:func:`common.kernels.occlusion.visible_from`), of unknown elevation or on an unknown
    pixel get NaN. Any image size: ``K`` belongs to ``classes``' resolution. ``T_odom_camera`` must be a
    rigid transform (callers check it once per message with :func:`common.geometry.check_rigid`).
    """
    cid = np.full(s.geom.shape, np.nan, np.float32)
    conf = np.full(s.geom.shape, np.nan, np.float32)
    T = np.asarray(T_odom_camera, np.float64)
    d = s.points - T[:3, 3].astype(np.float32)
    cam = d @ T[:3, :3].astype(np.float32)  # R^T (p - t) as row vectors
    h, w = classes.shape[:2]
    # Cells in front and within the image's column range (with a margin for distortion): any of them
    # may hide another from the camera, even one above or below the image; the others cannot.
    half = np.float32(1.5 * max(K[0, 2] + 0.5, w - K[0, 2] - 0.5) / K[0, 0])
    z = cam[:, 2]
    front = np.flatnonzero((z > MIN_DEPTH_M) & (np.abs(cam[:, 0]) <= half * z))
    if len(front) == 0:
        return CellLabels(cid, conf)
    uv = _pixels(cam[front], K, dist)
    col, row = np.floor(uv[:, 0] + 0.5), np.floor(uv[:, 1] + 0.5)
    hit = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    hit &= visible_from(T[:3, 3], s.points[front], step_m=s.geom.resolution_m)
    rows, cols = row[hit].astype(np.int64), col[hit].astype(np.int64)
    labels = classes[rows, cols]
    good = labels != UNKNOWN
    flat = s.flat[front[hit][good]]
    cid.ravel()[flat] = labels[good]
    conf.ravel()[flat] = confidence[rows, cols][good] if confidence is not None else 1.0
    return CellLabels(cid, conf)


def _pixels(cam: NDArray[np.float32], K: NDArray[np.float64], dist: NDArray[np.float64]) -> NDArray[np.floating]:
    """(u, v) of points in front of the camera; the general distortion model only where it is non-zero."""
    if np.any(np.asarray(dist) != 0) or K[0, 1] != 0:
        return project(cam, K, dist)[0]
    z = cam[:, 2]
    return np.stack([np.float32(K[0, 0]) * cam[:, 0] / z + np.float32(K[0, 2]),
                     np.float32(K[1, 1]) * cam[:, 1] / z + np.float32(K[1, 2])], axis=1)


class Blocks(NamedTuple):
    """A grid of 2 x 2 blocks of a map's cells, aligned to the global lattice of ``2 * resolution``.

    Blocks keep their place when the map moves by one cell (``sx``/``sy`` flip), so evidence kept on
    them can follow the map by whole blocks. The map's last row/column may lie outside every block.
    """

    geom: GridGeometry
    sx: int
    sy: int


def blocks_of(fine: GridGeometry) -> Blocks:
    """The 2 x 2 block grid of ``fine`` (fine cell ``[sx + 2i .. sx + 2i + 1]`` belongs to block ``i``)."""
    r = fine.resolution_m
    sx = int(round(fine.origin_xy_m[0] / r)) % 2
    sy = int(round(fine.origin_xy_m[1] / r)) % 2
    shape = ((fine.shape[0] - 1) // 2, (fine.shape[1] - 1) // 2)
    origin = (fine.origin_xy_m[0] + (sx + 0.5) * r, fine.origin_xy_m[1] + (sy + 0.5) * r)
    return Blocks(GridGeometry(2 * r, shape, origin, fine.frame_id), sx, sy)


def block_top(elevation: NDArray[np.float32], b: Blocks) -> NDArray[np.float32]:
    """Highest known height of each block (NaN where the block knows none): the surface a camera sees."""
    nx, ny = b.geom.shape
    e = elevation[b.sx:b.sx + 2 * nx, b.sy:b.sy + 2 * ny]
    return np.fmax(np.fmax(e[0::2, 0::2], e[1::2, 0::2]), np.fmax(e[0::2, 1::2], e[1::2, 1::2]))


def to_cells(layer: NDArray[np.float32], b: Blocks, shape: tuple[int, int]) -> NDArray[np.float32]:
    """A block layer spread back onto the map's cells (NaN for cells outside every block)."""
    out = np.full(shape, np.nan, np.float32)
    nx, ny = b.geom.shape
    out[b.sx:b.sx + 2 * nx, b.sy:b.sy + 2 * ny] = np.repeat(np.repeat(layer, 2, axis=0), 2, axis=1)
    return out
