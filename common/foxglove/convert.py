"""Our messages -> Foxglove schema messages (protobuf, from ``foxglove-schemas-protobuf``), and back for
the grid, so that what a Foxglove client decodes can be checked against our own map.

Conventions (Foxglove's schema reference): ``foxglove.Grid``'s ``pose`` is the corner of cell (0, 0)
in ``frame_id``; cells are row-major, a row runs along +x (``column_count`` = our ``nx``), rows along
+y; every layer is one packed field at its own offset in a cell. Our ``GridMap.origin`` is the centre
of cell [0, 0] and layers are indexed [ix, iy], so a layer is written transposed, and the pose is the
origin minus half a cell. NaN stays NaN (unknown).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud as FoxPointCloud
from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import FileDescriptor
from google.protobuf.message import Message as Proto
from google.protobuf.timestamp_pb2 import Timestamp
from numpy.typing import NDArray

from common.classes import colorize
from common.errors import DecodeError
from common.messages import GridMap, Health, Image, PointCloud, SemanticImage
from common.ros2.tf import invert, matrix_quaternion

F64 = NDArray[np.float64]

#: numpy dtype -> PackedElementField numeric type; other dtypes are written as float32.
_NUMERIC: dict[np.dtype[Any], int] = {np.dtype("u1"): PackedElementField.UINT8, np.dtype("i1"): PackedElementField.INT8,
            np.dtype("<u2"): PackedElementField.UINT16, np.dtype("<i2"): PackedElementField.INT16,
            np.dtype("<u4"): PackedElementField.UINT32, np.dtype("<i4"): PackedElementField.INT32,
            np.dtype("<f4"): PackedElementField.FLOAT32, np.dtype("<f8"): PackedElementField.FLOAT64}
_DTYPE: dict[int, np.dtype[Any]] = {v: k for k, v in _NUMERIC.items()}
#: Health status -> Log level.
_LEVEL = {"ok": Log.INFO, "degraded": Log.WARNING, "down": Log.ERROR}


def timestamp(stamp_ns: int) -> Timestamp:
    return Timestamp(seconds=stamp_ns // 1_000_000_000, nanos=stamp_ns % 1_000_000_000)


def stamp_ns_of(t: Timestamp) -> int:
    return int(t.seconds) * 1_000_000_000 + int(t.nanos)


def schema(cls: type[Proto]) -> tuple[str, bytes]:
    """``(schema name, serialized FileDescriptorSet)`` of a message class, dependencies first, as MCAP
    and the Foxglove WebSocket protocol carry a protobuf schema."""
    files: list[FileDescriptor] = []
    seen: set[str] = set()

    def add(fd: FileDescriptor) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        files.append(fd)

    add(cls.DESCRIPTOR.file)
    fds = descriptor_pb2.FileDescriptorSet()
    for fd in files:
        proto = fds.file.add()
        fd.CopyToProto(proto)
    return cls.DESCRIPTOR.full_name, fds.SerializeToString()


# ------------------------------------------------------------------------------------------------ grid


def grid(m: GridMap, layers: Sequence[str] | None = None) -> Grid:
    """``foxglove.Grid`` of ``m`` in ``m.frame_id``: the chosen layers (default all, sorted by name)
    as packed fields in their own numeric type; a dtype the schema lacks (int64, bool) goes as float32."""
    names = sorted(m.layers) if layers is None else list(layers)
    missing = [n for n in names if n not in m.layers]
    if missing:
        raise KeyError(f"layers {missing} are not in the map (it has {sorted(m.layers)})")
    dtypes: list[tuple[str, np.dtype[Any]]] = []
    for n in names:
        dt = np.dtype(m.layers[n].dtype).newbyteorder("<")
        dtypes.append((n, dt if dt in _NUMERIC else np.dtype("<f4")))
    cell = np.dtype(dtypes)  # packed: offsets are cumulative sizes
    offsets = np.cumsum([0] + [dt.itemsize for _, dt in dtypes])
    nx, ny = m.shape
    packed = np.empty((ny, nx), cell)
    for n, _ in dtypes:  # rows along +y, columns along +x; a contiguous transpose first is ~2x as fast
        packed[n] = np.ascontiguousarray(m.layers[n].T)
    g = Grid(timestamp=timestamp(m.stamp_ns), frame_id=m.frame_id, column_count=nx,
             row_stride=nx * cell.itemsize, cell_stride=cell.itemsize, data=packed.tobytes())
    half = m.resolution / 2.0
    g.pose.position.x, g.pose.position.y, g.pose.position.z = m.origin[0] - half, m.origin[1] - half, 0.0
    g.pose.orientation.w = 1.0
    g.cell_size.x = g.cell_size.y = m.resolution
    for (n, dt), off in zip(dtypes, offsets, strict=False):
        g.fields.add(name=n, offset=int(off), type=_NUMERIC[dt])
    return g


@dataclass(frozen=True)
class GridLayers:
    """A ``foxglove.Grid`` read back: layers indexed [ix, iy] as in our maps, the centre of cell [0, 0]."""

    stamp_ns: int
    frame_id: str
    resolution: float
    origin: tuple[float, float]
    shape: tuple[int, int]
    layers: dict[str, NDArray[Any]]


def grid_layers(g: Grid) -> GridLayers:
    """Decode a ``foxglove.Grid`` (axis-aligned, square cells) into our layout.

    :raises DecodeError: kind ``shape`` for inconsistent strides or sizes, ``dtype`` for an unknown field
        type, ``pose`` for a rotated grid or non-square cells.
    """
    if g.column_count <= 0 or g.cell_stride <= 0 or g.row_stride < g.column_count * g.cell_stride:
        raise DecodeError("Grid strides", "column_count > 0, row_stride >= column_count * cell_stride",
                          (g.column_count, g.cell_stride, g.row_stride), kind="shape")
    if len(g.data) % g.row_stride:
        raise DecodeError("Grid.data", f"whole rows of {g.row_stride} bytes", len(g.data), kind="shape")
    q = g.pose.orientation
    if (q.x, q.y, q.z) != (0.0, 0.0, 0.0) or g.cell_size.x != g.cell_size.y or g.cell_size.x <= 0:
        raise DecodeError("Grid.pose", "an axis-aligned grid with square cells",
                          ((q.x, q.y, q.z, q.w), (g.cell_size.x, g.cell_size.y)), kind="pose")
    ny, nx = len(g.data) // g.row_stride, g.column_count
    rows = np.frombuffer(g.data, np.uint8).reshape(ny, g.row_stride)
    raw: NDArray[np.uint8] = rows[:, :nx * g.cell_stride].reshape(ny, nx, g.cell_stride)
    layers: dict[str, NDArray[Any]] = {}
    for f in g.fields:
        if f.type not in _DTYPE:
            raise DecodeError(f"Grid.fields[{f.name!r}].type", "a numeric type", f.type, kind="dtype")
        dt = _DTYPE[f.type]
        if f.offset + dt.itemsize > g.cell_stride:
            raise DecodeError(f"Grid.fields[{f.name!r}].offset", f"<= {g.cell_stride - dt.itemsize}", f.offset,
                              kind="shape")
        cells = np.ascontiguousarray(raw[:, :, f.offset:f.offset + dt.itemsize]).view(dt)[:, :, 0]
        layers[f.name] = np.ascontiguousarray(cells.T)
    res = float(g.cell_size.x)
    return GridLayers(stamp_ns_of(g.timestamp), g.frame_id, res,
                      (g.pose.position.x + res / 2.0, g.pose.position.y + res / 2.0), (nx, ny), layers)


# ---------------------------------------------------------------------------------------------- sensors


def point_cloud(pc: PointCloud, max_points: int | None = None) -> FoxPointCloud:
    """``foxglove.PointCloud`` in the sensor's own frame (``frame_id``), x, y, z float32 and intensity
    when present; decimated by a regular stride to at most ``max_points``."""
    pts, inten = pc.points, pc.intensity
    if max_points is not None and len(pts) > max_points > 0:
        step = -(-len(pts) // max_points)
        pts = pts[::step]
        inten = inten[::step] if inten is not None else None
    cols = [pts.astype("<f4")] + ([inten.astype("<f4")[:, None]] if inten is not None else [])
    data = np.ascontiguousarray(np.hstack(cols))
    out = FoxPointCloud(timestamp=timestamp(pc.stamp_ns), frame_id=pc.frame_id, point_stride=4 * data.shape[1],
                        data=data.tobytes())
    out.pose.orientation.w = 1.0
    for i, name in enumerate(["x", "y", "z", "intensity"][:data.shape[1]]):
        out.fields.add(name=name, offset=4 * i, type=PackedElementField.FLOAT32)
    return out


def jpeg(rgb: NDArray[np.uint8], stamp_ns: int, frame_id: str, quality: int = 80) -> CompressedImage:
    """``foxglove.CompressedImage``, format ``jpeg``."""
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return CompressedImage(timestamp=timestamp(stamp_ns), frame_id=frame_id, data=buf.tobytes(), format="jpeg")


def camera_image(img: Image, quality: int = 80) -> CompressedImage:
    return jpeg(img.rgb, img.stamp_ns, img.frame_id, quality)


def semantic_image(sem: SemanticImage) -> CompressedImage:
    """The class image colour-coded with the Table-1 colours, as a lossless PNG (labels stay exact)."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(colorize(sem.classes)[..., ::-1]))
    if not ok:
        raise ValueError("PNG encoding failed")
    return CompressedImage(timestamp=timestamp(sem.stamp_ns), frame_id=sem.frame_id, data=buf.tobytes(), format="png")


# --------------------------------------------------------------------------------------- frames, health


def frame_transform(parent: str, child: str, T_parent_child: F64, stamp_ns: int) -> FrameTransform:
    T = np.asarray(T_parent_child, np.float64)
    ft = FrameTransform(timestamp=timestamp(stamp_ns), parent_frame_id=parent, child_frame_id=child)
    ft.translation.x, ft.translation.y, ft.translation.z = (float(v) for v in T[:3, 3])
    ft.rotation.x, ft.rotation.y, ft.rotation.z, ft.rotation.w = (float(v) for v in matrix_quaternion(T[:3, :3]))
    return ft


def frame_transforms(edges: Iterable[FrameTransform]) -> FrameTransforms:
    out = FrameTransforms()
    out.transforms.extend(edges)
    return out


def relative(T_odom_a: F64, T_odom_b: F64) -> F64:
    """``T_a_b`` from two poses in odom (e.g. base -> sensor from the odometry and the sensor's pose)."""
    return np.asarray(invert(np.asarray(T_odom_a, np.float64)) @ np.asarray(T_odom_b, np.float64), np.float64)


def health_log(h: Health) -> Log:
    """One ``foxglove.Log`` line for a service's health: level from its status, the detail and the
    sensors that are not ok."""
    bad = [f"{name}={s.get('state', '?')}" for name, s in sorted(h.sensors.items()) if s.get("state") != "ok"]
    text = f"{h.service}: {h.status}" + (f" ({h.detail})" if h.detail else "") + (f"; {', '.join(bad)}" if bad else "")
    return Log(timestamp=timestamp(h.stamp_ns), level=_LEVEL.get(h.status, Log.UNKNOWN), message=text,
               name=f"tta.{h.service}", file="", line=0)
