"""Labelling map cells from semantic images (pinhole projection of each cell's surface point)."""

from __future__ import annotations

from typing import NamedTuple, TypeVar

import numpy as np
from numpy.typing import NDArray

from common.classes import UNKNOWN
from common.geometry import GridGeometry, check_rigid
from common.kernels.occlusion import visible
from common.kernels.projection import MIN_DEPTH_M, project

G = TypeVar("G", bound=np.generic)


class CellLabels(NamedTuple):
    """Class id per cell (float32, NaN where the image says nothing) and its confidence."""

    class_id: NDArray[np.float32]
    confidence: NDArray[np.float32]


class Surface(NamedTuple):
    """The known cells of an elevation layer as 3-D points, computed once for every camera."""

    flat: NDArray[np.intp]
    xyz: NDArray[np.float32]
    """Rows x, y, z [m] of each known cell's surface point, shape (3, N)."""
    geom: GridGeometry


def surface(elevation: NDArray[np.float32], geom: GridGeometry) -> Surface:
    """Cell centres with their elevation, for the cells whose elevation is known."""
    flat = np.flatnonzero(np.isfinite(elevation).ravel())
    ix, iy = np.divmod(flat, geom.shape[1])
    r = geom.resolution_m
    xyz = np.empty((3, len(flat)), np.float32)
    xyz[0] = geom.origin_xy_m[0] + ix * r
    xyz[1] = geom.origin_xy_m[1] + iy * r
    xyz[2] = elevation.ravel()[flat]
    return Surface(flat, xyz, geom)


def label_cells(elevation: NDArray[np.float32], geom: GridGeometry, classes: NDArray[np.uint8],
                confidence: NDArray[np.float32] | None, K: NDArray[np.float64], dist: NDArray[np.float64],
                T_odom_camera: NDArray[np.float64]) -> CellLabels:
    """Project every known cell (x, y, elevation) into the image and read its class (see :func:`label`)."""
    check_rigid(T_odom_camera, "T_odom_camera")
    return label(surface(elevation, geom), classes, confidence, K, dist, T_odom_camera)


class Hits(NamedTuple):
    """What one image says about the cells of a :class:`Surface`: flat cell index, class, confidence."""

    cells: NDArray[np.intp]
    class_id: NDArray[np.uint8]
    confidence: NDArray[np.float32]


def hits(s: Surface, classes: NDArray[np.uint8], confidence: NDArray[np.float32] | None,
         K: NDArray[np.float64], dist: NDArray[np.float64], T_odom_camera: NDArray[np.float64]) -> Hits:
    """The cells of ``s`` one image labels, each once, with the class and confidence of its pixel.

    Cells behind the camera, outside the image, hidden from the camera behind nearer terrain or an
    obstacle (:func:`common.kernels.occlusion.visible_from`) or on an unknown pixel are left out. Any
    image size: ``K`` belongs to ``classes``' resolution. ``T_odom_camera`` must be a rigid transform
    (callers check it once per message with :func:`common.geometry.check_rigid`). A missing
    ``confidence`` counts as 1.
    """
    T = np.asarray(T_odom_camera, np.float64)
    d = s.xyz - T[:3, 3].astype(np.float32)[:, None]  # subtract first: odom coordinates may be large
    cam = T[:3, :3].T.astype(np.float32) @ d  # R^T (p - t)
    h, w = classes.shape[:2]
    # Cells in front and within the image's column range (with a margin for distortion): any of them
    # may hide another from the camera, even one above or below the image; the others cannot.
    half = np.float32(1.5 * max(K[0, 2] + 0.5, w - K[0, 2] - 0.5) / K[0, 0])
    z = cam[2]
    front = np.flatnonzero((z > MIN_DEPTH_M) & (np.abs(cam[0]) <= half * z))
    if len(front) == 0:
        return Hits(np.zeros(0, np.intp), np.zeros(0, np.uint8), np.zeros(0, np.float32))
    u, v = _pixels(cam[:, front], K, dist)
    col, row = np.floor(u + np.float32(0.5)), np.floor(v + np.float32(0.5))
    hit = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    hit &= visible(T[:3, 3], s.xyz[:, front], step_m=s.geom.resolution_m)
    pix = row[hit].astype(np.intp) * w + col[hit].astype(np.intp)
    labels = classes.reshape(-1)[pix]
    good = labels != UNKNOWN
    pix, labels = pix[good], labels[good]
    conf = (confidence.reshape(-1)[pix].astype(np.float32) if confidence is not None
            else np.ones(len(pix), np.float32))
    return Hits(s.flat[front[hit][good]], labels, conf)


def label(s: Surface, classes: NDArray[np.uint8], confidence: NDArray[np.float32] | None,
          K: NDArray[np.float64], dist: NDArray[np.float64], T_odom_camera: NDArray[np.float64]) -> CellLabels:
    """Class and confidence per cell from one image (:func:`hits` on the grid; NaN where it says nothing)."""
    cid = np.full(s.geom.shape, np.nan, np.float32)
    conf = np.full(s.geom.shape, np.nan, np.float32)
    hs = hits(s, classes, confidence, K, dist, T_odom_camera)
    cid.ravel()[hs.cells] = hs.class_id
    conf.ravel()[hs.cells] = hs.confidence
    return CellLabels(cid, conf)


def _pixels(cam: NDArray[np.float32], K: NDArray[np.float64],
            dist: NDArray[np.float64]) -> tuple[NDArray[np.floating], NDArray[np.floating]]:
    """(u, v) of (3, N) optical-frame points in front of the camera; the general distortion model only
    where it is non-zero."""
    if np.any(np.asarray(dist) != 0) or K[0, 1] != 0:
        uv = project(cam.T, K, dist)[0]
        return uv[:, 0], uv[:, 1]
    inv_z = np.float32(1.0) / cam[2]
    return (np.float32(K[0, 0]) * cam[0] * inv_z + np.float32(K[0, 2]),
            np.float32(K[1, 1]) * cam[1] * inv_z + np.float32(K[1, 2]))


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


def to_cells(layer: NDArray[G], b: Blocks, shape: tuple[int, int], fill: float = np.nan) -> NDArray[G]:
    """A block layer spread back onto the map's cells (``fill`` for cells outside every block)."""
    out = np.full(shape, fill, layer.dtype)
    nx, ny = b.geom.shape
    cols = np.empty((nx, ny, 2), layer.dtype)  # each block value twice along y ...
    cols[..., 0] = layer
    cols[..., 1] = layer
    rows = out[b.sx:b.sx + 2 * nx, b.sy:b.sy + 2 * ny].reshape(nx, 2, 2 * ny)
    rows[:, 0] = cols.reshape(nx, 2 * ny)  # ... then each such row twice along x
    rows[:, 1] = cols.reshape(nx, 2 * ny)
    return out
