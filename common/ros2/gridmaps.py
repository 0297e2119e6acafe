"""Our GridMap <-> nav_msgs/OccupancyGrid and grid_map_msgs/GridMap CDR.

Our grid (docs/conventions.md): a layer is indexed ``[ix, iy]`` from the -x/-y corner, ``origin`` the
centre of cell [0, 0], cell ``[ix, iy]`` centred at ``origin + (ix, iy) * resolution`` [m].

- nav_msgs/OccupancyGrid: ``width = nx``, ``height = ny``, ``info.origin`` the lower-left *corner* of
  cell 0 (our ``origin - resolution / 2``), identity orientation, ``data[ix + iy * width]`` (x fastest);
  values 0..100 (100 = occupied), -1 unknown. From a traversability layer (1 = free):
  ``round(100 * (1 - t))``, clipped to 0..100, NaN -> -1.
- grid_map_msgs/GridMap: ``info.pose`` the geometric centre of the map, ``length = n * resolution``;
  grid_map's index (0, 0) is the +x/+y corner, growing towards -x/-y, so its matrix is our layer
  flipped on both axes; each layer a column-major Float32MultiArray, ``dim = [("column_index", ny,
  nx * ny), ("row_index", nx, nx)]``, ``data = layer[::-1, ::-1].T.ravel()``; NaN unknown.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common import layers as L
from common.errors import DecodeError
from common.messages import GridMap
from common.ros2.typestore import (
    DEFAULT_DISTRO,
    GRID_MAP,
    OCCUPANCY_GRID,
    Distro,
    checked,
    deserialize,
    frame_of,
    header,
    msg_class,
    quaternion_of,
    serialize,
    stamp_of,
    xyz_of,
)

F32 = NDArray[np.float32]


def _pose(distro: Distro, x: float, y: float) -> Any:
    """A geometry_msgs/Pose at (x, y, 0) [m] with the identity orientation."""
    point = msg_class("geometry_msgs/msg/Point", distro)(x=float(x), y=float(y), z=0.0)
    q = msg_class("geometry_msgs/msg/Quaternion", distro)(x=0.0, y=0.0, z=0.0, w=1.0)
    return msg_class("geometry_msgs/msg/Pose", distro)(position=point, orientation=q)


# --- OccupancyGrid ----------------------------------------------------------------------------------


def occupancy_values(traversability: NDArray[Any]) -> NDArray[np.int8]:
    """(nx, ny) traversability in [0, 1] (NaN unknown) -> int8 occupancy ``round(100 * (1 - t))``
    clipped to 0..100 (half to even, as Python's ``round``), NaN -> -1; same indexing."""
    t = np.asarray(traversability, np.float64)
    with np.errstate(invalid="ignore"):
        occ = np.clip(np.rint(100.0 * (1.0 - t)), 0, 100)
    return np.where(np.isnan(t), -1, occ).astype(np.int8)


def encode_occupancy_grid(m: GridMap, layer: str = L.T_FUSED, frame_id: str | None = None,
                          distro: Distro = DEFAULT_DISTRO) -> bytes:
    """Our fused GridMap -> CDR nav_msgs/OccupancyGrid of one traversability layer (default ``t_fused``).

    ``header.stamp`` and ``info.map_load_time`` = ``m.stamp_ns``; ``header.frame_id`` = ``frame_id`` or
    ``m.frame_id``. Conventions in the module docstring.

    :raises ValueError: when the map has no such layer or its shape is not ``m.shape``.
    """
    if layer not in m.layers:
        raise ValueError(f"map has no layer {layer!r}; it has {sorted(m.layers)}")
    values = occupancy_values(m.layers[layer])
    nx, ny = m.shape
    if values.shape != (nx, ny):
        raise ValueError(f"layer {layer!r} has shape {values.shape}, the map {m.shape}")
    res = float(m.resolution)
    hdr = header(m.stamp_ns, frame_id or m.frame_id, distro)
    info = msg_class("nav_msgs/msg/MapMetaData", distro)(
        map_load_time=hdr.stamp, resolution=res, width=nx, height=ny,
        origin=_pose(distro, m.origin[0] - res / 2, m.origin[1] - res / 2))
    msg = msg_class(OCCUPANCY_GRID, distro)(header=hdr, info=info, data=np.ascontiguousarray(values.T).ravel())
    return serialize(msg, OCCUPANCY_GRID, distro)


@dataclass(frozen=True, eq=False)
class OccupancyGridData:
    """A decoded OccupancyGrid: ``values`` int8 (nx, ny) indexed ``[ix, iy]`` as our grids (-1 unknown),
    ``origin_xyz`` the lower-left corner of cell 0 [m] and ``origin_quaternion`` (x, y, z, w)."""

    stamp_ns: int
    frame_id: str
    resolution: float
    origin_xyz: tuple[float, float, float]
    origin_quaternion: tuple[float, float, float, float]
    values: NDArray[np.int8]

    @property
    def cell0_center_xy(self) -> tuple[float, float]:
        """Centre of cell [0, 0] [m] (our ``origin``), valid for the identity orientation."""
        h = self.resolution / 2
        return (self.origin_xyz[0] + h, self.origin_xyz[1] + h)


def _resolution(res: float, what: str) -> float:
    if not (math.isfinite(res) and res > 0):
        raise DecodeError(what, "finite > 0", res, "geometry")
    return float(res)


@checked(OCCUPANCY_GRID)
def decode_occupancy_grid(raw: bytes, distro: Distro = DEFAULT_DISTRO) -> OccupancyGridData:
    """CDR nav_msgs/OccupancyGrid -> :class:`OccupancyGridData` (``values[ix, iy] = data[ix + iy * width]``).

    :raises DecodeError: kind ``shape`` when ``len(data) != width * height`` or either is 0,
        ``geometry`` for a resolution that is not finite and > 0, ``pose`` for a bad origin.
    """
    m = deserialize(raw, OCCUPANCY_GRID, distro)
    nx, ny = int(m.info.width), int(m.info.height)
    data = np.asarray(m.data, np.int8)
    if nx < 1 or ny < 1 or data.size != nx * ny:
        raise DecodeError("OccupancyGrid.data", f"width {nx} x height {ny} cells (both >= 1)", data.size, "shape")
    origin = xyz_of(m.info.origin.position)
    if not np.isfinite(origin).all():
        raise DecodeError("OccupancyGrid.info.origin.position", "finite", origin.tolist(), "pose")
    q = quaternion_of(m.info.origin.orientation, "OccupancyGrid.info.origin.orientation")
    return OccupancyGridData(stamp_of(m.header), frame_of(m.header.frame_id),
                             _resolution(float(m.info.resolution), "OccupancyGrid.info.resolution"),
                             (float(origin[0]), float(origin[1]), float(origin[2])),
                             (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                             np.ascontiguousarray(data.reshape(ny, nx).T))


# --- grid_map_msgs/GridMap --------------------------------------------------------------------------


def encode_grid_map(m: GridMap, layers: Sequence[str] | None = None, frame_id: str | None = None,
                    distro: Distro = DEFAULT_DISTRO) -> bytes:
    """Our GridMap -> CDR grid_map_msgs/GridMap with ``layers`` (default: all, in the map's order) as
    float32 (NaN unknown); ``basic_layers`` are those of :data:`common.layers.BASIC` present.

    :raises ValueError: for a layer the map does not have or a layer whose shape is not ``m.shape``.
    """
    names = list(m.layers) if layers is None else list(layers)
    missing = [n for n in names if n not in m.layers]
    if missing:
        raise ValueError(f"map has no layer(s) {missing}; it has {sorted(m.layers)}")
    nx, ny = m.shape
    res = float(m.resolution)
    dim_t = msg_class("std_msgs/msg/MultiArrayDimension", distro)
    layout = msg_class("std_msgs/msg/MultiArrayLayout", distro)(
        dim=[dim_t(label="column_index", size=ny, stride=nx * ny), dim_t(label="row_index", size=nx, stride=nx)],
        data_offset=0)
    arrays = []
    for n in names:
        a = np.asarray(m.layers[n], np.float32)
        if a.shape != (nx, ny):
            raise ValueError(f"layer {n!r} has shape {a.shape}, the map {m.shape}")
        arrays.append(msg_class("std_msgs/msg/Float32MultiArray", distro)(
            layout=layout, data=np.ascontiguousarray(a[::-1, ::-1].T).ravel()))
    centre = (m.origin[0] + (nx - 1) * res / 2, m.origin[1] + (ny - 1) * res / 2)
    info = msg_class("grid_map_msgs/msg/GridMapInfo", distro)(
        resolution=res, length_x=nx * res, length_y=ny * res, pose=_pose(distro, *centre))
    msg = msg_class(GRID_MAP, distro)(
        header=header(m.stamp_ns, frame_id or m.frame_id, distro), info=info, layers=names,
        basic_layers=[b for b in L.BASIC if b in names], data=arrays, outer_start_index=0, inner_start_index=0)
    return serialize(msg, GRID_MAP, distro)


@dataclass(frozen=True, eq=False)
class GridMapData:
    """A decoded grid_map_msgs/GridMap with its layers in our convention: (nx, ny) float32 indexed
    ``[ix, iy]`` from the -x/-y corner. ``center_xyz`` is ``info.pose.position`` [m], ``orientation``
    its quaternion (x, y, z, w), ``length_xy`` [m]."""

    stamp_ns: int
    frame_id: str
    resolution: float
    length_xy: tuple[float, float]
    center_xyz: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    layers: dict[str, F32]
    basic_layers: tuple[str, ...]
    shape: tuple[int, int]

    @property
    def origin_xy(self) -> tuple[float, float]:
        """Centre of our cell [0, 0] [m]: ``centre - (n - 1) / 2 * resolution``; identity orientation."""
        return (self.center_xyz[0] - (self.shape[0] - 1) * self.resolution / 2,
                self.center_xyz[1] - (self.shape[1] - 1) * self.resolution / 2)

    def to_gridmap(self, robot_xy: tuple[float, float] | None = None, seq: int = 0) -> GridMap:
        """Our GridMap message of these layers (``robot_xy`` defaults to the map centre)."""
        xy = robot_xy or (self.center_xyz[0], self.center_xyz[1])
        return GridMap(self.stamp_ns, self.frame_id, self.resolution, self.origin_xy, self.shape, xy, seq,
                       dict(self.layers))


def _grid_matrix(arr: Any, name: str) -> NDArray[np.float32]:
    """One Float32MultiArray -> grid_map's (rows = x, cols = y) matrix, column- or row-major."""
    dims = list(arr.layout.dim)
    labels = [d.label for d in dims]
    if labels not in (["column_index", "row_index"], ["row_index", "column_index"]):
        raise DecodeError(f"GridMap.data[{name}].layout.dim", "labels column_index, row_index (either order)",
                          labels, "layout")
    data = np.asarray(arr.data, np.float32)[int(arr.layout.data_offset):]
    outer, inner = int(dims[0].size), int(dims[1].size)
    if outer < 1 or inner < 1 or data.size != outer * inner:
        raise DecodeError(f"GridMap.data[{name}]", f"{outer} x {inner} values (both >= 1)", data.size, "shape")
    grid = data.reshape(outer, inner)  # the last dim runs fastest
    return grid.T if labels[0] == "column_index" else grid


@checked(GRID_MAP)
def decode_grid_map(raw: bytes, distro: Distro = DEFAULT_DISTRO) -> GridMapData:
    """CDR grid_map_msgs/GridMap -> :class:`GridMapData`: each layer un-flipped into our ``[ix, iy]``
    order, the circular-buffer start indices (``outer`` = row = x, ``inner`` = column = y) undone.

    :raises DecodeError: kind ``layout`` for dims other than column_index/row_index, ``shape`` for
        data of the wrong size, layers of different shapes, a count of arrays other than of layers or
        lengths that are not ``n * resolution``; ``geometry`` for a bad resolution.
    """
    m = deserialize(raw, GRID_MAP, distro)
    names = [str(n) for n in m.layers]
    if len(names) != len(m.data) or len(set(names)) != len(names):
        raise DecodeError("GridMap.layers", f"{len(m.data)} distinct names, one per data array", names, "shape")
    res = _resolution(float(m.info.resolution), "GridMap.info.resolution")
    out: dict[str, F32] = {}
    shape: tuple[int, int] | None = None
    for n, arr in zip(names, m.data, strict=True):
        g = _grid_matrix(arr, n)
        if shape is not None and g.shape != shape:
            raise DecodeError(f"GridMap.data[{n}]", f"shape {shape} of the first layer", g.shape, "shape")
        shape = (int(g.shape[0]), int(g.shape[1]))
        g = np.roll(g, (-int(m.outer_start_index), -int(m.inner_start_index)), axis=(0, 1))
        out[n] = np.ascontiguousarray(g[::-1, ::-1])
    length = (float(m.info.length_x), float(m.info.length_y))
    if shape is None:
        shape = (int(round(length[0] / res)), int(round(length[1] / res)))
    if any(not abs(span - k * res) <= 1e-6 * max(1.0, span) for span, k in zip(length, shape, strict=True)):
        raise DecodeError("GridMap.info.length", f"{shape} cells x {res} m", length, "shape")
    c = xyz_of(m.info.pose.position)
    if not np.isfinite(c).all():
        raise DecodeError("GridMap.info.pose.position", "finite", c.tolist(), "pose")
    q = quaternion_of(m.info.pose.orientation, "GridMap.info.pose.orientation")
    return GridMapData(stamp_of(m.header), frame_of(m.header.frame_id), res, length,
                       (float(c[0]), float(c[1]), float(c[2])), (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                       out, tuple(str(b) for b in m.basic_layers), shape)
