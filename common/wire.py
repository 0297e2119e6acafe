"""Low-level wire helpers: the array encoding and the message header of DESIGN.md section 5.

An array travels as ``{"dtype": "<f4", "shape": [..], "data": <bin>}``, little-endian, C order.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.errors import DecodeError

VERSION = 1
SCHEMA_PREFIX = "tta/"

#: Largest rank and size of one array dimension accepted on the wire (beyond any sensor or map).
MAX_RANK = 4
MAX_DIM = 1 << 31
#: dtypes that may appear on the wire (little-endian or byte-order free).
WIRE_DTYPES = frozenset({"|u1", "|i1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8", "<f2", "<f4", "<f8", "|b1"})


def pack_array(a: NDArray[Any]) -> dict[str, Any]:
    """Encode an array; big-endian or non-contiguous input is converted first."""
    a = np.asarray(a)
    if a.dtype.byteorder == ">" or (a.dtype.byteorder == "=" and not np.little_endian):
        a = a.astype(a.dtype.newbyteorder("<"))
    a = np.ascontiguousarray(a)
    if a.dtype.str not in WIRE_DTYPES:
        raise DecodeError("array", f"one of {sorted(WIRE_DTYPES)}", a.dtype.str, "dtype")
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


def unpack_array(field: str, d: object, dtypes: frozenset[str] | tuple[str, ...],
                 shape: tuple[int | None, ...] | None) -> NDArray[Any]:
    """Decode and check one array field. ``shape`` entries of None match any size; None = any rank.

    Raises DecodeError naming the field on a bad layout, dtype, shape or byte length. The result is
    read-only (it views the message buffer).
    """
    if not isinstance(d, dict) or not {"dtype", "shape", "data"} <= d.keys():
        raise DecodeError(field, "array map {dtype, shape, data}", type(d).__name__, "layout")
    dt, shp, data = d["dtype"], d["shape"], d["data"]
    if not isinstance(dt, str) or dt not in dtypes:
        raise DecodeError(field + ".dtype", f"one of {sorted(dtypes)}", dt, "dtype")
    if (not isinstance(shp, list | tuple) or len(shp) > MAX_RANK
            or not all(isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= MAX_DIM for n in shp)):
        raise DecodeError(field + ".shape", f"list of at most {MAX_RANK} ints in [0, {MAX_DIM}]", shp, "shape")
    if shape is not None and (len(shp) != len(shape)
                              or any(e is not None and e != n for e, n in zip(shape, shp, strict=True))):
        raise DecodeError(field + ".shape", list(shape), list(shp), "shape")
    if not isinstance(data, bytes | bytearray | memoryview):
        raise DecodeError(field + ".data", "bin", type(data).__name__, "layout")
    dtype = np.dtype(dt)
    expected = math.prod(shp) * dtype.itemsize  # Python ints: a huge shape cannot wrap around
    if len(data) != expected:
        raise DecodeError(field + ".data", f"{expected} bytes for {dt} {list(shp)}", f"{len(data)} bytes", "length")
    return np.frombuffer(data, dtype=dtype).reshape(shp)


def header(schema: str, stamp_ns: int, frame_id: str) -> dict[str, Any]:
    """The four header fields every message starts with."""
    return {"schema": SCHEMA_PREFIX + schema, "v": VERSION, "stamp_ns": int(stamp_ns), "frame_id": frame_id}


def check_header(m: object, schema: str) -> dict[str, Any]:
    """Check the header of a decoded msgpack map; return the map."""
    if not isinstance(m, dict):
        raise DecodeError("message", "msgpack map", type(m).__name__, "layout")
    if m.get("schema") != SCHEMA_PREFIX + schema:
        raise DecodeError("schema", SCHEMA_PREFIX + schema, m.get("schema"), "schema")
    if m.get("v") != VERSION:
        raise DecodeError("v", VERSION, m.get("v"), "version")
    if not isinstance(m.get("stamp_ns"), int) or isinstance(m.get("stamp_ns"), bool):
        raise DecodeError("stamp_ns", "int [ns]", m.get("stamp_ns"), "type")
    if not isinstance(m.get("frame_id"), str):
        raise DecodeError("frame_id", "str", m.get("frame_id"), "type")
    return m
