"""Grid geometry and rigid transforms (conventions: docs/conventions.md).

A grid covers ``shape = (nx, ny)`` cells of ``resolution_m`` metres. Array index ``[ix, iy]``: the
first axis runs along +x of the frame, the second along +y. The centre of cell ``[ix, iy]`` is
``(origin_x + ix * resolution, origin_y + iy * resolution)``; ``origin`` is the centre of cell [0, 0].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, TypeVar

import cv2
import numpy as np
from numpy.typing import NDArray

from common.errors import GeometryMismatch, InvalidInput

FloatArray = NDArray[np.floating]
A = TypeVar("A", bound=NDArray[Any])


@dataclass(frozen=True)
class GridGeometry:
    """Where a grid lies: cell size [m], cell counts (nx, ny), centre of cell [0, 0] [m], frame."""

    resolution_m: float
    shape: tuple[int, int]
    origin_xy_m: tuple[float, float]
    frame_id: str = "odom"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise GeometryMismatch("resolution_m", "finite > 0", self.resolution_m)
        if len(self.shape) != 2 or min(self.shape) < 1:
            raise GeometryMismatch("shape", "(nx >= 1, ny >= 1)", self.shape)

    @classmethod
    def centered(cls, center_xy_m: tuple[float, float], length_m: tuple[float, float],
                 resolution_m: float, frame_id: str = "odom") -> GridGeometry:
        """Grid of ``length_m`` (x, y) around ``center_xy_m``, its cells on the lattice ``k * resolution``.

        Snapping the centre to the lattice means that maps moved by whole cells share cell centres.
        """
        nx, ny = (max(1, int(round(L / resolution_m))) for L in length_m)
        cx = round(center_xy_m[0] / resolution_m) * resolution_m
        cy = round(center_xy_m[1] / resolution_m) * resolution_m
        origin = (cx - (nx // 2) * resolution_m, cy - (ny // 2) * resolution_m)
        return cls(resolution_m, (nx, ny), origin, frame_id)

    @property
    def length_m(self) -> tuple[float, float]:
        """Extent along x and y [m]."""
        return (self.shape[0] * self.resolution_m, self.shape[1] * self.resolution_m)

    @property
    def center_xy_m(self) -> tuple[float, float]:
        """Centre of cell ``[nx // 2, ny // 2]`` [m]."""
        return self.center_of(self.shape[0] // 2, self.shape[1] // 2)

    def center_of(self, ix: float, iy: float) -> tuple[float, float]:
        """Centre of cell ``[ix, iy]`` in the grid frame [m]."""
        return (self.origin_xy_m[0] + ix * self.resolution_m, self.origin_xy_m[1] + iy * self.resolution_m)

    def index_of(self, xy: FloatArray) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Cell indices (ix, iy) of points ``xy`` (..., 2) [m]: nearest cell centre; may lie outside."""
        xy = np.asarray(xy, np.float64)
        ix = np.floor((xy[..., 0] - self.origin_xy_m[0]) / self.resolution_m + 0.5).astype(np.int64)
        iy = np.floor((xy[..., 1] - self.origin_xy_m[1]) / self.resolution_m + 0.5).astype(np.int64)
        return ix, iy

    def contains(self, ix: NDArray[np.int64], iy: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Mask of indices that lie inside the grid."""
        return (ix >= 0) & (ix < self.shape[0]) & (iy >= 0) & (iy < self.shape[1])

    def cell_centers(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(x, y) of every cell centre, each of shape (nx, ny) [m]."""
        x = self.origin_xy_m[0] + np.arange(self.shape[0]) * self.resolution_m
        y = self.origin_xy_m[1] + np.arange(self.shape[1]) * self.resolution_m
        return np.meshgrid(x, y, indexing="ij")

    def shift_cells(self, other: GridGeometry) -> tuple[int, int]:
        """Whole-cell offset (dx, dy) of ``other``'s origin from this one's; both on one lattice."""
        if other.resolution_m != self.resolution_m or other.shape != self.shape:
            raise GeometryMismatch("grid", (self.resolution_m, self.shape), (other.resolution_m, other.shape))
        dx = (other.origin_xy_m[0] - self.origin_xy_m[0]) / self.resolution_m
        dy = (other.origin_xy_m[1] - self.origin_xy_m[1]) / self.resolution_m
        return int(round(dx)), int(round(dy))


def shifted(grid: A, dx: int, dy: int, fill: float = np.nan) -> A:
    """Content of ``grid`` re-indexed for an origin moved by (dx, dy) cells; cells that enter get ``fill``.

    ``out[ix, iy] = grid[ix + dx, iy + dy]`` where that index exists.
    """
    nx, ny = grid.shape[:2]
    out: A = np.full_like(grid, fill)
    if abs(dx) >= nx or abs(dy) >= ny:
        return out
    src_x = slice(max(dx, 0), nx + min(dx, 0))
    dst_x = slice(max(-dx, 0), nx + min(-dx, 0))
    src_y = slice(max(dy, 0), ny + min(dy, 0))
    dst_y = slice(max(-dy, 0), ny + min(-dy, 0))
    out[dst_x, dst_y] = grid[src_x, src_y]
    return out


def check_rigid(T_in: FloatArray, what: str, tol: float = 1e-3) -> NDArray[np.float64]:
    """Return ``T`` as float64 (4, 4) after checking it is a finite rigid transform; else InvalidInput."""
    T: NDArray[np.float64] = np.asarray(T_in, dtype=np.float64)
    if T.shape != (4, 4):
        raise InvalidInput(what, f"shape {T.shape}, expected (4, 4)", "pose")
    if not np.all(np.isfinite(T)):
        raise InvalidInput(what, "non-finite values", "pose")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=tol) or abs(np.linalg.det(R) - 1.0) > tol:
        raise InvalidInput(what, "rotation part is not orthonormal with det +1", "pose")
    if not np.allclose(T[3], (0.0, 0.0, 0.0, 1.0), atol=tol):
        raise InvalidInput(what, f"last row {T[3].tolist()}, expected [0, 0, 0, 1]", "pose")
    return T


def transform_points(T: FloatArray, points: FloatArray) -> NDArray[np.float32]:
    """Apply a 4x4 transform to (N, 3) points; returns float32 (N, 3)."""
    T = np.asarray(T, np.float64)
    p = np.ascontiguousarray(points, np.float32).reshape(-1, 1, 3)
    if len(p) == 0:
        return np.empty((0, 3), np.float32)
    out = cv2.transform(p, T[:3].astype(np.float32)).reshape(-1, 3)  # one pass, SIMD
    return np.asarray(out, np.float32)


def rot_z(yaw_rad: float) -> NDArray[np.float64]:
    """Rotation about +z as a 4x4 transform."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    T = np.eye(4)
    T[:2, :2] = ((c, -s), (s, c))
    return T


def rot_y(pitch_rad: float) -> NDArray[np.float64]:
    """Rotation about +y as a 4x4 transform (positive pitch turns +x towards -z)."""
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    T = np.eye(4)
    T[0, 0], T[0, 2], T[2, 0], T[2, 2] = c, s, -s, c
    return T


def translation(x: float, y: float, z: float) -> NDArray[np.float64]:
    """Pure translation as a 4x4 transform."""
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


#: Rotation from a camera's optical frame (z forward, x right, y down) to its body frame (x fwd, z up).
R_BODY_OPTICAL = np.array(
    [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
