"""sensor_msgs/PointCloud2 field layout -> numpy columns; pure numpy, no rosbags needed.

A PointCloud2 stores ``height`` rows of ``width`` points; each point is a ``point_step``-byte record
holding the fields at their ``offset`` (padding allowed anywhere), each row ``row_step`` bytes (row
padding allowed), in the byte order ``is_bigendian`` says. An unorganised cloud has ``height = 1``;
an organised one is read row by row, so point ``k`` is row ``k // width``, column ``k % width``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from common.errors import DecodeError

#: sensor_msgs/PointField datatype -> numpy type (without byte order).
DATATYPES: Final = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
#: PointField datatypes FLOAT32 and FLOAT64.
FLOAT_DATATYPES: Final = frozenset({7, 8})


def pointcloud2_fields(fields: Sequence[Any], point_step: int, row_step: int, height: int, width: int,
                       big_endian: bool, data: NDArray[np.uint8] | bytes,
                       names: Sequence[str]) -> dict[str, NDArray[np.float64]]:
    """Decode the named scalar fields of a PointCloud2 payload, each as float64 (height * width,).

    :param fields: the message's PointField list (``name``, ``offset``, ``datatype``, ``count``); of a
        field with ``count > 1`` the first element is read.
    :param point_step: bytes per point; ``row_step``: bytes per row (>= ``width * point_step``).
    :raises DecodeError: on a missing field (kind ``field``), an unknown datatype (``dtype``), a field
        that overruns ``point_step`` or a payload shorter than ``height * row_step`` (``shape``).
    """
    by_name = {f.name: f for f in fields}
    order = ">" if big_endian else "<"
    buf = np.frombuffer(data, np.uint8)
    if min(point_step, row_step, height, width) < 0 or height * row_step > buf.size or width * point_step > row_step:
        raise DecodeError("PointCloud2.data", f"height {height} x row_step {row_step} bytes, rows of width {width} "
                          f"x point_step {point_step}", f"{buf.size} bytes", "shape")
    rows = buf[:height * row_step].reshape(height, row_step)[:, :width * point_step]
    records = np.ascontiguousarray(rows).reshape(height * width, point_step)
    out: dict[str, NDArray[np.float64]] = {}
    for name in names:
        f = by_name.get(name)
        if f is None:
            raise DecodeError("PointCloud2.fields", f"a field {name!r}", sorted(by_name), "field")
        if f.datatype not in DATATYPES:
            raise DecodeError(f"PointCloud2.fields.{name}.datatype", sorted(DATATYPES), f.datatype, "dtype")
        dt = np.dtype(order + DATATYPES[f.datatype])
        if f.offset < 0 or f.offset + dt.itemsize > point_step:
            raise DecodeError(f"PointCloud2.fields.{name}.offset", f"inside point_step {point_step}", f.offset, "shape")
        raw = np.ascontiguousarray(records[:, f.offset:f.offset + dt.itemsize])
        with np.errstate(invalid="ignore"):  # NaN payloads of any bit pattern stay NaN
            out[name] = raw.view(dt).ravel().astype(np.float64)
    return out
