"""Wire messages of DESIGN.md section 5: one frozen dataclass per message, one symmetric codec.

``encode(msg) -> bytes`` and ``decode(payload, Type) -> msg`` are driven by the field specs below, so
every message is checked the same way: schema, version, field types, array dtype, shape (symbolic
dimensions such as ``N`` or ``H`` must agree across fields) and byte length. Any violation raises
:class:`common.errors.DecodeError` naming the field.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, TypeVar, get_args

import msgpack
import numpy as np
from numpy.typing import NDArray

from common.errors import DecodeError
from common.wire import check_header, header, pack_array, unpack_array

F32 = frozenset({"<f4"})
FLOAT = frozenset({"<f4", "<f8"})
U8 = frozenset({"|u1"})
LAYER_DTYPES = frozenset({"<f4", "<f8", "|u1", "<u2", "<u4", "<i4"})

#: A service's health status, worst last: the one definition (the kit and the REST APIs import it).
Status = Literal["ok", "degraded", "down"]

Dim = int | str | None
Shape = tuple[Dim, ...]


@dataclass(frozen=True)
class ArraySpec:
    """An array field: allowed dtypes, allowed shapes (alternatives), decoded dtype, optional."""

    dtypes: frozenset[str]
    shapes: tuple[Shape, ...]
    as_dtype: str | None = None
    optional: bool = False


@dataclass(frozen=True)
class ScalarSpec:
    """A scalar field: ``str``, ``int``, ``float``, ``xy`` (two finite floats), ``shape2``, ``dict``."""

    kind: str
    choices: tuple[str, ...] = ()
    optional: bool = False


def _arr(dtypes: frozenset[str], *shapes: Shape, as_dtype: str | None = None, optional: bool = False) -> Any:
    spec = ArraySpec(dtypes, shapes, as_dtype, optional)
    return field(default=None, metadata={"wire": spec}) if optional else field(metadata={"wire": spec})


def _val(kind: str, *choices: str, optional: bool = False, default: Any = dataclasses.MISSING) -> Any:
    spec = ScalarSpec(kind, choices, optional)
    if default is not dataclasses.MISSING:
        return field(default=default, metadata={"wire": spec})
    if optional:
        return field(default=None, metadata={"wire": spec})
    return field(metadata={"wire": spec})


def _pose(optional: bool = False) -> Any:
    return _arr(FLOAT, (4, 4), as_dtype="<f8", optional=optional)


class Message:
    """Base of all wire messages. Subclasses are frozen dataclasses with ``SCHEMA``."""

    SCHEMA: ClassVar[str]
    stamp_ns: int
    frame_id: str


@dataclass(frozen=True, eq=False)
class PointCloud(Message):
    """3-D points in ``frame_id`` [m] with the pose of that frame in ``odom`` at capture."""

    SCHEMA: ClassVar[str] = "PointCloud"
    stamp_ns: int
    frame_id: str
    sensor: str = _val("str")
    kind: Literal["lidar", "stereo", "depth"] = _val("str", "lidar", "stereo", "depth")
    points: NDArray[np.float32] = _arr(F32, ("N", 3))
    T_odom_sensor: NDArray[np.float64] = _pose()
    intensity: NDArray[np.float32] | None = _arr(F32, ("N",), optional=True)
    pose_cov: NDArray[np.float64] | None = _arr(FLOAT, (6, 6), as_dtype="<f8", optional=True)


@dataclass(frozen=True, eq=False)
class Image(Message):
    """A camera image in its optical frame (z forward, x right, y down), optional metric depth."""

    SCHEMA: ClassVar[str] = "Image"
    stamp_ns: int
    frame_id: str
    camera: str = _val("str")
    rgb: NDArray[np.uint8] = _arr(U8, ("H", "W", 3))
    K: NDArray[np.float64] = _arr(FLOAT, (3, 3), as_dtype="<f8")
    dist: NDArray[np.float64] = _arr(FLOAT, (5,), as_dtype="<f8")
    T_odom_camera: NDArray[np.float64] = _pose()
    depth: NDArray[np.float32] | None = _arr(F32, ("H", "W"), optional=True)


@dataclass(frozen=True, eq=False)
class StereoPair(Message):
    """A rectified stereo pair; ``K`` of the rectified left camera, ``T_odom_camera`` its optical frame."""

    SCHEMA: ClassVar[str] = "StereoPair"
    stamp_ns: int
    frame_id: str
    camera: str = _val("str")
    left: NDArray[np.uint8] = _arr(U8, ("H", "W"), ("H", "W", 3))
    right: NDArray[np.uint8] = _arr(U8, ("H", "W"), ("H", "W", 3))
    K: NDArray[np.float64] = _arr(FLOAT, (3, 3), as_dtype="<f8")
    baseline_m: float = _val("float")
    T_odom_camera: NDArray[np.float64] = _pose()


@dataclass(frozen=True, eq=False)
class Odometry(Message):
    """Pose of the robot base in ``odom``; ``twist`` = (vx, vy, vz, wx, wy, wz) in the base frame."""

    SCHEMA: ClassVar[str] = "Odometry"
    stamp_ns: int
    frame_id: str
    T_odom_base: NDArray[np.float64] = _pose()
    cov: NDArray[np.float64] | None = _arr(FLOAT, (6, 6), as_dtype="<f8", optional=True)
    twist: NDArray[np.float64] | None = _arr(FLOAT, (6,), as_dtype="<f8", optional=True)


@dataclass(frozen=True, eq=False)
class SemanticImage(Message):
    """Per-pixel class ids (0-12, 255 unknown) of one camera frame, with the model that made them."""

    SCHEMA: ClassVar[str] = "SemanticImage"
    stamp_ns: int
    frame_id: str
    camera: str = _val("str")
    classes: NDArray[np.uint8] = _arr(U8, ("H", "W"))
    K: NDArray[np.float64] = _arr(FLOAT, (3, 3), as_dtype="<f8")
    dist: NDArray[np.float64] = _arr(FLOAT, (5,), as_dtype="<f8")
    T_odom_camera: NDArray[np.float64] = _pose()
    model: str = _val("str")
    tier: str = _val("str")
    density: float = _val("float")
    latency_ms: float = _val("float")
    confidence: NDArray[np.float32] | None = _arr(F32, ("H", "W"), optional=True)


@dataclass(frozen=True, eq=False)
class GridMap(Message):
    """A stack of named (nx, ny) layers on one grid; conventions in docs/conventions.md."""

    SCHEMA: ClassVar[str] = "GridMap"
    stamp_ns: int
    frame_id: str
    resolution: float = _val("float")
    origin: tuple[float, float] = _val("xy")
    shape: tuple[int, int] = _val("shape2")
    robot_xy: tuple[float, float] = _val("xy")
    seq: int = _val("int")
    layers: dict[str, NDArray[Any]] = _val("layers")


@dataclass(frozen=True, eq=False)
class MapPreview(Message):
    """A map quantised and compressed for a narrow link (``map/<name>/preview``, docs/wire-format.md):
    the grid of a GridMap, and per layer ``{"q": quantisation, "data": zlib bytes}``; common/preview.py
    makes and expands it."""

    SCHEMA: ClassVar[str] = "MapPreview"
    stamp_ns: int
    frame_id: str
    map: str = _val("str", "elevation", "fused")
    resolution: float = _val("float")
    origin: tuple[float, float] = _val("xy")
    shape: tuple[int, int] = _val("shape2")
    robot_xy: tuple[float, float] = _val("xy")
    seq: int = _val("int")
    codec: str = _val("str", "zlib")
    layers: dict[str, dict[str, Any]] = _val("packed")


@dataclass(frozen=True, eq=False)
class Health(Message):
    """A service's health. ``info`` is this project's extension: small scalars (tier, density, ...)."""

    SCHEMA: ClassVar[str] = "Health"
    stamp_ns: int
    frame_id: str
    service: str = _val("str")
    status: Status = _val("str", *get_args(Status))
    sensors: dict[str, dict[str, Any]] = _val("sensors")
    counters: dict[str, int] = _val("counters")
    config_version: int = _val("int")
    detail: str = _val("str", default="")
    info: dict[str, Any] | None = _val("info", optional=True)


@dataclass(frozen=True, eq=False)
class Config(Message):
    """The full validated tunable settings tree with its version."""

    SCHEMA: ClassVar[str] = "Config"
    stamp_ns: int
    frame_id: str
    version: int = _val("int")
    body: dict[str, Any] = _val("dict")


M = TypeVar("M", bound=Message)

MESSAGE_TYPES: dict[str, type[Message]] = {
    t.SCHEMA: t for t in (PointCloud, Image, StereoPair, Odometry, SemanticImage, GridMap, MapPreview, Health,
                          Config)
}


def _encode_value(spec: ScalarSpec | ArraySpec, value: Any) -> Any:
    if isinstance(spec, ArraySpec):
        return pack_array(value)
    if spec.kind == "layers":
        return {name: pack_array(a) for name, a in value.items()}
    if spec.kind in ("xy", "shape2"):
        return list(value)
    if spec.kind == "float":
        return float(value)
    return value


def to_dict(msg: Message) -> dict[str, Any]:
    """The msgpack-ready map of a message."""
    out = header(msg.SCHEMA, msg.stamp_ns, msg.frame_id)
    for f in dataclasses.fields(msg):  # type: ignore[arg-type]
        spec = f.metadata.get("wire")
        value = getattr(msg, f.name)
        if spec is None or value is None:
            continue
        out[f.name] = _encode_value(spec, value)
    return out


def encode(msg: Message) -> bytes:
    """Serialise a message to one msgpack payload (encoding ``application/msgpack``)."""
    out: bytes = msgpack.packb(to_dict(msg), use_bin_type=True)
    return out


def _bind_shape(name: str, spec: ArraySpec, d: object, dims: dict[str, int]) -> NDArray[Any]:
    errors: list[DecodeError] = []
    for shape in spec.shapes:
        concrete = tuple(dims.get(e) if isinstance(e, str) else e for e in shape)
        try:
            a = unpack_array(name, d, spec.dtypes, concrete)
        except DecodeError as err:
            if err.kind != "shape":
                raise
            errors.append(err)
            continue
        for dim, n in zip(shape, a.shape, strict=True):
            if isinstance(dim, str):
                dims.setdefault(dim, n)
        return a.astype(spec.as_dtype) if spec.as_dtype and a.dtype.str != spec.as_dtype else a
    want = " or ".join(str(list(s)) for s in spec.shapes)
    raise DecodeError(name + ".shape", want, errors[0].got if errors else None, "shape")


def _decode_scalar(name: str, spec: ScalarSpec, v: Any) -> Any:
    k = spec.kind
    if k == "str":
        if not isinstance(v, str) or (spec.choices and v not in spec.choices):
            raise DecodeError(name, " | ".join(spec.choices) or "str", v, "type")
        return v
    if k == "int":
        if not isinstance(v, int) or isinstance(v, bool):
            raise DecodeError(name, "int", v, "type")
        return v
    if k == "float":
        if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
            raise DecodeError(name, "finite number", v, "type")
        return float(v)
    if k in ("xy", "shape2"):
        ok_t = int if k == "shape2" else (int, float)
        if (not isinstance(v, list | tuple) or len(v) != 2
                or not all(isinstance(x, ok_t) and not isinstance(x, bool) for x in v)
                or not all(math.isfinite(x) for x in v) or (k == "shape2" and min(v) < 1)):
            raise DecodeError(name, "[x, y] finite" if k == "xy" else "[nx, ny] positive ints", v, "type")
        return (float(v[0]), float(v[1])) if k == "xy" else (int(v[0]), int(v[1]))
    if k in ("dict", "layers", "counters", "sensors", "info", "packed"):
        if not isinstance(v, dict) or not all(isinstance(key, str) for key in v):
            raise DecodeError(name, "map with string keys", type(v).__name__, "type")
        bad = next((key for key, x in v.items() if not _VALUE_CHECKS.get(k, _anything)(x)), None)
        if bad is not None:
            raise DecodeError(f"{name}.{bad}", _VALUE_WANTED[k], v[bad], "type")
        return v
    raise AssertionError(f"unknown spec kind {k}")


def _anything(x: object) -> bool:
    return True


def _is_int64(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and -(1 << 63) <= x < (1 << 63)


def _is_sensor_state(x: object) -> bool:
    if not isinstance(x, dict) or set(x) != {"age_s", "state"} or x["state"] not in ("ok", "stale"):
        return False
    age = x["age_s"]
    return age is None or (isinstance(age, int | float) and not isinstance(age, bool) and math.isfinite(age))


def _is_info_value(x: object) -> bool:
    if x is None or isinstance(x, str | bool) or _is_int64(x):
        return True
    if isinstance(x, float):
        return math.isfinite(x)
    return isinstance(x, dict) and all(isinstance(a, str) and _is_int64(b) for a, b in x.items())


#: Quantisations of a MapPreview layer (common/preview.py).
PREVIEW_QUANTS = ("unit8", "u8", "u16", "f16")


def _is_packed_layer(x: object) -> bool:
    return (isinstance(x, dict) and set(x) == {"q", "data"} and x["q"] in PREVIEW_QUANTS
            and isinstance(x["data"], bytes))


#: Value checks of the typed maps of Health (counters, sensor states, info scalars) and MapPreview.
_VALUE_CHECKS = {"counters": _is_int64, "sensors": _is_sensor_state, "info": _is_info_value,
                 "packed": _is_packed_layer}
_VALUE_WANTED = {"counters": "int64", "sensors": "{age_s: finite number | null, state: ok | stale}",
                 "packed": f"{{q: {' | '.join(PREVIEW_QUANTS)}, data: bytes}}",
                 "info": "str, finite number, bool, null or {str: int}"}


def from_dict(m: object, cls: type[M]) -> M:
    """Check and convert a decoded msgpack map into ``cls``."""
    m = check_header(m, cls.SCHEMA)
    kwargs: dict[str, Any] = {"stamp_ns": m["stamp_ns"], "frame_id": m["frame_id"]}
    dims: dict[str, int] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        spec = f.metadata.get("wire")
        if spec is None:
            continue
        if f.name not in m or m[f.name] is None:
            if spec.optional or f.default is not dataclasses.MISSING:
                continue
            raise DecodeError(f.name, "present", "missing", "missing")
        v = m[f.name]
        kwargs[f.name] = _bind_shape(f.name, spec, v, dims) if isinstance(spec, ArraySpec) else _decode_scalar(
            f.name, spec, v)
    if cls is GridMap:
        kwargs["layers"] = _decode_layers(kwargs["layers"], kwargs["shape"])
    return cls(**kwargs)


def _decode_layers(raw: dict[str, Any], shape: tuple[int, int]) -> dict[str, NDArray[Any]]:
    return {name: unpack_array(f"layers.{name}", d, LAYER_DTYPES, shape) for name, d in raw.items()}


def unpack(payload: bytes | bytearray | memoryview) -> object:
    """msgpack bytes -> Python object, with malformed input reported as DecodeError."""
    try:
        return msgpack.unpackb(payload, raw=False)
    except (ValueError, msgpack.UnpackException, TypeError) as e:
        raise DecodeError("payload", "one msgpack map", f"{type(e).__name__}: {e}", "msgpack") from None


def decode(payload: bytes | bytearray | memoryview, cls: type[M]) -> M:
    """Deserialise and check one payload as ``cls``; raises DecodeError, and only DecodeError, for any
    input (an unforeseen failure deep in a check is reported as kind ``invalid``)."""
    return _from_dict_checked(unpack(payload), cls)


def _from_dict_checked(m: object, cls: type[M]) -> M:
    """:func:`from_dict`, with any unforeseen failure of a check reported as DecodeError kind ``invalid``."""
    try:
        return from_dict(m, cls)
    except DecodeError:
        raise
    except (TypeError, ValueError, KeyError, IndexError, OverflowError, MemoryError) as e:
        raise DecodeError(cls.SCHEMA, "a well-formed message", f"{type(e).__name__}: {e}", "invalid") from None


def decode_any(payload: bytes | bytearray | memoryview) -> Message:
    """Deserialise a payload of any known schema."""
    m = unpack(payload)
    schema = m.get("schema") if isinstance(m, dict) else None
    cls = MESSAGE_TYPES.get(schema[4:]) if isinstance(schema, str) and schema.startswith("tta/") else None
    if cls is None:
        raise DecodeError("schema", sorted("tta/" + s for s in MESSAGE_TYPES), schema, "schema")
    return _from_dict_checked(m, cls)
