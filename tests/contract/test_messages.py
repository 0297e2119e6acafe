"""Wire contract: every message round-trips, matches its golden file, and bad payloads are refused."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest

from common.errors import DecodeError
from common.messages import (
    MESSAGE_TYPES,
    GridMap,
    Image,
    PointCloud,
    decode,
    decode_any,
    encode,
    to_dict,
)
from tests.contract.examples import examples

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden"
EXAMPLES = examples()


def same(a: Any, b: Any) -> bool:
    """Field-by-field equality with arrays compared by dtype, shape and value (NaN == NaN)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and all(same(getattr(a, f.name), getattr(b, f.name))
                                          for f in dataclasses.fields(a))
    return bool(a == b)


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_decode_inverts_encode(name: str) -> None:
    msg = EXAMPLES[name]
    assert same(decode(encode(msg), type(msg)), msg)
    assert same(decode_any(encode(msg)), msg)


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_encoding_matches_golden_file(name: str) -> None:
    golden = (GOLDEN / f"{name}.msgpack").read_bytes()
    assert encode(EXAMPLES[name]) == golden, "wire format changed: regenerate with tests/contract/make_golden.py"
    assert same(decode(golden, type(EXAMPLES[name])), EXAMPLES[name])


def test_every_message_type_has_an_example() -> None:
    assert set(EXAMPLES) == set(MESSAGE_TYPES)


def test_header_fields_follow_the_contract() -> None:
    m = msgpack.unpackb(encode(EXAMPLES["PointCloud"]), raw=False)
    assert m["schema"] == "tta/PointCloud" and m["v"] == 1 and isinstance(m["stamp_ns"], int)
    assert m["points"]["dtype"] == "<f4" and m["points"]["shape"] == [10, 3]
    assert len(m["points"]["data"]) == 10 * 3 * 4


def tamper(name: str, **changes: Any) -> bytes:
    d = to_dict(EXAMPLES[name])
    for path, value in changes.items():
        node = d
        parts = path.split("__")
        for p in parts[:-1]:
            node = node[p]
        if value is KeyError:
            del node[parts[-1]]
        else:
            node[parts[-1]] = value
    return msgpack.packb(d, use_bin_type=True)


BAD = {
    "wrong schema": ("PointCloud", {"schema": "tta/Image"}, "schema"),
    "unknown version": ("PointCloud", {"v": 2}, "version"),
    "float stamp": ("PointCloud", {"stamp_ns": 1.5}, "type"),
    "bool stamp": ("PointCloud", {"stamp_ns": True}, "type"),
    "missing points": ("PointCloud", {"points": KeyError}, "missing"),
    "points as float64": ("PointCloud", {"points__dtype": "<f8"}, "dtype"),
    "big-endian points": ("PointCloud", {"points__dtype": ">f4"}, "dtype"),
    "points (N, 4)": ("PointCloud", {"points__shape": [10, 4]}, "shape"),
    "truncated array data": ("PointCloud", {"points__data": b"\0" * 12}, "length"),
    "intensity length differs from points": ("PointCloud", {"intensity__shape": [5],
                                                            "intensity__data": b"\0" * 20}, "shape"),
    "unknown cloud kind": ("PointCloud", {"kind": "radar"}, "type"),
    "pose 3x3": ("PointCloud", {"T_odom_sensor__shape": [3, 3], "T_odom_sensor__data": b"\0" * 72}, "shape"),
    "rgb not uint8": ("Image", {"rgb__dtype": "<u2", "rgb__data": b"\0" * (6 * 8 * 3 * 2)}, "dtype"),
    "depth size differs from rgb": ("Image", {"depth__shape": [3, 8], "depth__data": b"\0" * 96}, "shape"),
    "stereo right differs from left": ("StereoPair", {"right__shape": [6, 4], "right__data": b"\0" * 24}, "shape"),
    "grid layer of the wrong shape": ("GridMap", {"layers__elevation__shape": [5, 4]}, "shape"),
    "grid shape not positive": ("GridMap", {"shape": [0, 5]}, "type"),
    "non-finite resolution": ("GridMap", {"resolution": float("nan")}, "type"),
    "health status unknown": ("Health", {"status": "fine"}, "type"),
    "array given as list": ("Odometry", {"T_odom_base": [[1.0] * 4] * 4}, "layout"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_payload_is_refused_with_a_typed_error(case: str) -> None:
    name, changes, kind = BAD[case]
    with pytest.raises(DecodeError) as e:
        decode(tamper(name, **changes), type(EXAMPLES[name]))
    assert e.value.kind == kind, str(e.value)


@pytest.mark.parametrize("payload", [b"", b"\xc1", b"not msgpack at all", msgpack.packb([1, 2, 3])])
def test_garbage_is_refused(payload: bytes) -> None:
    with pytest.raises(DecodeError):
        decode(payload, PointCloud)


def test_decode_any_refuses_unknown_schema() -> None:
    with pytest.raises(DecodeError) as e:
        decode_any(msgpack.packb({"schema": "tta/Nope", "v": 1}))
    assert e.value.kind == "schema"


def test_decoded_arrays_are_read_only() -> None:
    msg = decode(encode(EXAMPLES["PointCloud"]), PointCloud)
    with pytest.raises(ValueError):
        msg.points[0, 0] = 1.0


def test_grid_map_layers_keep_nan_and_dtype() -> None:
    m = decode(encode(EXAMPLES["GridMap"]), GridMap)
    assert m.layers["elevation"].dtype == np.float32 and np.isnan(m.layers["elevation"][0, 0])


def test_intrinsics_accept_float32_and_decode_to_float64() -> None:
    img = EXAMPLES["Image"]
    f32 = dataclasses.replace(img, K=img.K.astype(np.float32))
    assert decode(encode(f32), Image).K.dtype == np.float64
