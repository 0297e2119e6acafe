"""rosbags typestores per ROS 2 distro, with grid_map_msgs registered, and checked CDR (de)serialisation.

A payload is CDR with its 4-byte encapsulation header (``00 01 00 00`` little-endian, ``00 00 00 00``
big-endian; rosbags reads both). Deserialising untrusted bytes raises :class:`DecodeError` (kind
``cdr``) and nothing else. Time is integer nanoseconds since the Unix epoch (``stamp_ns``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, Final, Literal, ParamSpec, TypeVar, get_args

import numpy as np
from numpy.typing import NDArray
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from common.errors import DecodeError

P = ParamSpec("P")
R = TypeVar("R")
Distro = Literal["humble", "jazzy", "kilted"]
DISTROS: Final[tuple[str, ...]] = get_args(Distro)
DEFAULT_DISTRO: Final = "jazzy"
_STORES: Final = {"humble": Stores.ROS2_HUMBLE, "jazzy": Stores.ROS2_JAZZY, "kilted": Stores.ROS2_KILTED}

POINTCLOUD2: Final = "sensor_msgs/msg/PointCloud2"
IMAGE: Final = "sensor_msgs/msg/Image"
CAMERA_INFO: Final = "sensor_msgs/msg/CameraInfo"
ODOMETRY: Final = "nav_msgs/msg/Odometry"
TF_MESSAGE: Final = "tf2_msgs/msg/TFMessage"
OCCUPANCY_GRID: Final = "nav_msgs/msg/OccupancyGrid"
GRID_MAP: Final = "grid_map_msgs/msg/GridMap"
GRID_MAP_INFO: Final = "grid_map_msgs/msg/GridMapInfo"

#: grid_map_msgs/msg/GridMapInfo.msg of grid_map's humble and jazzy branches (identical).
GRIDMAP_INFO_MSG: Final = """\
# Resolution of the grid [m/cell].
float64 resolution

# Length in x-direction [m].
float64 length_x

# Length in y-direction [m].
float64 length_y

# Pose of the grid map center in the frame defined in `header` [m].
geometry_msgs/Pose pose
"""

#: grid_map_msgs/msg/GridMap.msg of grid_map's humble and jazzy branches (identical).
GRIDMAP_MSG: Final = """\
# Header (time and frame)
std_msgs/Header header

# Grid map header
GridMapInfo info

# Grid map layer names.
string[] layers

# Grid map basic layer names (optional). The basic layers
# determine which layers from `layers` need to be valid
# in order for a cell of the grid map to be valid.
string[] basic_layers

# Grid map data.
std_msgs/Float32MultiArray[] data

# Row start index (default 0).
uint16 outer_start_index

# Column start index (default 0).
uint16 inner_start_index
"""


def check_distro(distro: str) -> Distro:
    """``distro`` if it is one of :data:`DISTROS`; else ValueError."""
    if distro not in DISTROS:
        raise ValueError(f"ROS 2 distro {distro!r} is not one of {DISTROS}")
    return distro  # type: ignore[return-value]


@functools.cache
def typestore(distro: Distro = DEFAULT_DISTRO) -> Typestore:
    """The rosbags typestore of ``distro`` with grid_map_msgs GridMapInfo and GridMap registered.

    One instance per distro, built once; callers must not register further types in it.
    """
    ts = get_typestore(_STORES[check_distro(distro)])
    ts.register({**get_types_from_msg(GRIDMAP_INFO_MSG, GRID_MAP_INFO), **get_types_from_msg(GRIDMAP_MSG, GRID_MAP)})
    return ts


def msg_class(ros_type: str, distro: Distro = DEFAULT_DISTRO) -> Any:
    """The rosbags message class of ``ros_type`` (e.g. ``"nav_msgs/msg/OccupancyGrid"``)."""
    return typestore(distro).types[ros_type]


def deserialize(raw: bytes | bytearray | memoryview, ros_type: str, distro: Distro = DEFAULT_DISTRO) -> Any:
    """One CDR payload (header included) -> a rosbags message object of ``ros_type``.

    :raises DecodeError: kind ``cdr`` for anything rosbags cannot read: an empty or unknown
        encapsulation header, a truncated payload, trailing bytes beyond CDR's 3 bytes of padding,
        or the bytes of another type whose lengths do not add up.
    """
    if not isinstance(raw, bytes | bytearray | memoryview):
        raise DecodeError(ros_type, "CDR bytes", type(raw).__name__, "cdr")
    data = bytes(raw)
    if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
        raise DecodeError(ros_type, "CDR with encapsulation header 00 01 (or 00 00)", data[:4].hex() or "0 bytes",
                          "cdr")
    try:
        return typestore(distro).deserialize_cdr(data, ros_type)
    except Exception as e:  # an untrusted payload into a third-party parser: every failure is a bad message
        raise DecodeError(ros_type, "a well-formed CDR payload", f"{type(e).__name__}: {e}", "cdr") from None


def serialize(msg: object, ros_type: str, distro: Distro = DEFAULT_DISTRO) -> bytes:
    """A rosbags message object -> little-endian CDR bytes, encapsulation header ``00 01 00 00`` included."""
    return bytes(typestore(distro).serialize_cdr(msg, ros_type))


def stamp_of(header: Any) -> int:
    """``header.stamp`` (builtin_interfaces/Time: ``sec``, ``nanosec``) as integer nanoseconds.

    :raises DecodeError: kind ``stamp`` when ``nanosec`` is not below 10^9.
    """
    sec, nsec = int(header.stamp.sec), int(header.stamp.nanosec)
    if not 0 <= nsec < 1_000_000_000:
        raise DecodeError("header.stamp.nanosec", "0 <= nanosec < 1e9", nsec, "stamp")
    return sec * 1_000_000_000 + nsec


def header(stamp_ns: int, frame_id: str, distro: Distro = DEFAULT_DISTRO) -> Any:
    """A std_msgs/Header for ``stamp_ns`` [ns since the epoch] and ``frame_id``.

    :raises ValueError: if the stamp's seconds do not fit builtin_interfaces/Time's int32.
    """
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    if not -(1 << 31) <= sec < (1 << 31):
        raise ValueError(f"stamp_ns {stamp_ns} does not fit builtin_interfaces/Time (int32 seconds)")
    stamp = msg_class("builtin_interfaces/msg/Time", distro)(sec=sec, nanosec=nsec)
    return msg_class("std_msgs/msg/Header", distro)(stamp=stamp, frame_id=frame_id)


def checked(ros_type: str) -> Callable[[Callable[P, R]], Callable[P, R]]:
    """Decorator of a decoder: an unforeseen failure of its checks on a deserialised message (a
    TypeError, ValueError, ... deep in numpy) is reported as DecodeError kind ``invalid``."""
    def wrap(fn: Callable[P, R]) -> Callable[P, R]:
        @functools.wraps(fn)
        def inner(*args: P.args, **kwargs: P.kwargs) -> R:
            try:
                return fn(*args, **kwargs)
            except DecodeError:
                raise
            except (TypeError, ValueError, KeyError, IndexError, AttributeError, OverflowError) as e:
                raise DecodeError(ros_type, "a usable message", f"{type(e).__name__}: {e}", "invalid") from None
        return inner
    return wrap


def frame_of(frame_id: str) -> str:
    """A ROS frame id without a leading '/' (tf2 strips it too)."""
    return str(frame_id).lstrip("/")


def xyz_of(v: Any) -> NDArray[np.float64]:
    """A geometry_msgs Point or Vector3 as (3,) float64."""
    return np.array([v.x, v.y, v.z], np.float64)


def quaternion_of(q: Any, what: str) -> NDArray[np.float64]:
    """A geometry_msgs/Quaternion as a unit (x, y, z, w) float64; DecodeError kind ``pose`` naming
    ``what`` if it is zero or not finite."""
    a = np.array([q.x, q.y, q.z, q.w], np.float64)
    with np.errstate(over="ignore"):
        n = float(np.linalg.norm(a)) if np.isfinite(a).all() else math.nan
    if not (math.isfinite(n) and n > 1e-9):
        raise DecodeError(what, "a finite non-zero quaternion", a.tolist(), "pose")
    return a / n
