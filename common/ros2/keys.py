"""Key expressions, liveliness tokens and attachments of ROS 2 over Zenoh (rmw_zenoh and zenoh-bridge-ros2dds).

- rmw_zenoh data key: ``<domain>/<topic without its outer '/'>/<pkg>::msg::dds_::<Type>_/<hash>``, the
  hash ``RIHS01_<sha256 hex>`` from Jazzy on and the literal ``TypeHashNotSupported`` on Humble.
- zenoh-bridge-ros2dds key: the topic without its leading '/', under the bridge's optional namespace.
- Liveliness tokens: ``@ros2_lv/<dom>/<zid>/<nid>/<eid>/<MP|MS|...>/<enclave>/<ns>/<node>[/<topic>/<type>/
  <hash>/<qos>]``, '/' inside a part written as '%'.
- Attachment of every rmw_zenoh sample: ``<q seq, <q source timestamp [ns], varint 16, 16-byte GID``;
  early releases labelled each value with a length-prefixed string.

Builders raise ValueError on bad arguments; parsers of received strings and bytes raise
:class:`common.errors.DecodeError`.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from typing import Final, Literal, NamedTuple

from common.errors import DecodeError
from common.ros2.typestore import DEFAULT_DISTRO, Distro, check_distro, typestore

#: The hash chunk of Humble's keys (rmw_zenoh PR #388).
HASH_NOT_SUPPORTED: Final = "TypeHashNotSupported"
#: grid_map_msgs/msg/GridMap's RIHS01 hash as rosbags computes it from the humble/jazzy .msg texts; not
#: confirmed on a ROS build, so pass ``type_hash=`` to override it where a robot disagrees.
GRID_MAP_HASH: Final = "RIHS01_343b0e72887541beda6b035cc053f2d6fffaad9d6dcb2773c15a808dfca31fde"
ADMIN_SPACE: Final = "@ros2_lv"
EntityKind = Literal["MP", "MS"]

_NAME_TOKEN = r"[A-Za-z_][A-Za-z0-9_]*"
_TOPIC = re.compile(rf"^/?{_NAME_TOKEN}(/{_NAME_TOKEN})*$")
_ROS_TYPE = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/msg/([A-Za-z][A-Za-z0-9_]*)$")
_DDS_TYPE = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)::msg::dds_::([A-Za-z][A-Za-z0-9_]*)_$")
_HASH = re.compile(r"^(RIHS01_[0-9a-f]{64}|TypeHashNotSupported)$")
_ZID = re.compile(r"^[0-9a-f]{1,32}$")


# --- names ------------------------------------------------------------------------------------------


def topic_name(topic: str) -> str:
    """The fully qualified ROS topic name: ``"velodyne_points"`` or ``"/velodyne_points"`` -> ``"/velodyne_points"``.

    :raises ValueError: unless every '/'-separated token is ``[A-Za-z_][A-Za-z0-9_]*``.
    """
    if not isinstance(topic, str) or not _TOPIC.match(topic):
        raise ValueError(f"topic {topic!r} is not a ROS name (tokens [A-Za-z_][A-Za-z0-9_]* separated by '/')")
    return topic if topic.startswith("/") else "/" + topic


def dds_type_name(ros_type: str) -> str:
    """``"sensor_msgs/msg/PointCloud2"`` -> ``"sensor_msgs::msg::dds_::PointCloud2_"``; ValueError otherwise."""
    m = _ROS_TYPE.match(ros_type) if isinstance(ros_type, str) else None
    if m is None:
        raise ValueError(f"ROS type {ros_type!r} is not of the form <package>/msg/<Type>")
    return f"{m[1]}::msg::dds_::{m[2]}_"


def ros_type_name(dds_type: str) -> str:
    """``"sensor_msgs::msg::dds_::PointCloud2_"`` -> ``"sensor_msgs/msg/PointCloud2"``; DecodeError otherwise."""
    m = _DDS_TYPE.match(dds_type) if isinstance(dds_type, str) else None
    if m is None:
        raise DecodeError("key.type", "<package>::msg::dds_::<Type>_", dds_type, "key")
    return f"{m[1]}/msg/{m[2]}"


def type_hash(ros_type: str, distro: Distro = DEFAULT_DISTRO) -> str:
    """The key's hash chunk of ``ros_type`` on ``distro``: ``TypeHashNotSupported`` on Humble, else
    ``RIHS01_<hex>`` from rosbags' ``hash_rihs01`` on that distro's typestore (grid_map_msgs included).

    :raises ValueError: for an unknown distro or a type the typestore does not hold.
    """
    dds_type_name(ros_type)
    if check_distro(distro) == "humble":
        return HASH_NOT_SUPPORTED
    ts = typestore(distro)
    if ros_type not in ts.types:
        raise ValueError(f"type {ros_type!r} is not in the {distro} typestore")
    return ts.hash_rihs01(ros_type)


# --- data keys --------------------------------------------------------------------------------------


class DataKey(NamedTuple):
    """A parsed rmw_zenoh data key: domain id, fully qualified topic, ROS type name, hash chunk."""

    domain: int
    topic: str
    ros_type: str
    type_hash: str


def _domain(domain: int) -> int:
    if not isinstance(domain, int) or isinstance(domain, bool) or domain < 0:
        raise ValueError(f"ROS domain id {domain!r} is not a non-negative integer")
    return domain


def data_key(topic: str, ros_type: str, distro: Distro = DEFAULT_DISTRO, domain: int = 0,
             type_hash_override: str | None = None) -> str:
    """The rmw_zenoh key of a topic, e.g. ``0/velodyne_points/sensor_msgs::msg::dds_::PointCloud2_/RIHS01_9198…``.

    :param type_hash_override: the hash chunk to use instead of the computed one (``RIHS01_<hex>`` or
        ``TypeHashNotSupported``), for types whose hash a robot computes differently.
    :raises ValueError: on a bad topic, type, distro, domain or override.
    """
    h = type_hash(ros_type, distro) if type_hash_override is None else type_hash_override
    if not _HASH.match(h):
        raise ValueError(f"type hash {h!r} is neither RIHS01_<64 hex digits> nor {HASH_NOT_SUPPORTED}")
    return f"{_domain(domain)}/{topic_name(topic)[1:]}/{dds_type_name(ros_type)}/{h}"


def data_key_expr(topic: str, ros_type: str, domain: int = 0) -> str:
    """The subscription key expression of a topic that accepts any hash chunk (so any distro):
    ``0/velodyne_points/sensor_msgs::msg::dds_::PointCloud2_/*``."""
    return f"{_domain(domain)}/{topic_name(topic)[1:]}/{dds_type_name(ros_type)}/*"


def parse_data_key(key: str) -> DataKey:
    """A received rmw_zenoh data key -> :class:`DataKey` (the topic with its leading '/').

    :raises DecodeError: kind ``key`` for anything not of the form ``<domain>/<topic>/<type>/<hash>``.
    """
    parts = key.split("/") if isinstance(key, str) else []
    if len(parts) < 4 or not parts[0].isdigit():
        raise DecodeError("key", "<domain>/<topic>/<pkg>::msg::dds_::<Type>_/<hash>", key, "key")
    if not _HASH.match(parts[-1]):
        raise DecodeError("key.hash", f"RIHS01_<64 hex digits> or {HASH_NOT_SUPPORTED}", parts[-1], "key")
    topic = "/" + "/".join(parts[1:-2])
    if not _TOPIC.match(topic):
        raise DecodeError("key.topic", "a ROS topic name", topic, "key")
    return DataKey(int(parts[0]), topic, ros_type_name(parts[-2]), parts[-1])


def bridge_key(topic: str, namespace: str | None = None) -> str:
    """The zenoh-bridge-ros2dds key of a topic: the topic without its leading '/', prefixed by the
    bridge's ``namespace`` (which applies to ``/tf`` too): ``("/robot/points", "/botX")`` ->
    ``"botX/robot/points"``."""
    t = topic_name(topic)[1:]
    if namespace is None or namespace.strip("/") == "":
        return t
    return f"{topic_name(namespace.rstrip('/'))[1:]}/{t}"


# --- liveliness tokens ------------------------------------------------------------------------------

#: rmw/types.h enum values.
RELIABLE: Final = 1
BEST_EFFORT: Final = 2
TRANSIENT_LOCAL: Final = 1
VOLATILE: Final = 2
KEEP_LAST: Final = 1
KEEP_ALL: Final = 2
AUTOMATIC: Final = 1


@dataclass(frozen=True)
class Qos:
    """A QoS profile with rmw/types.h enum values; defaults are rmw_zenoh's (RELIABLE, VOLATILE,
    KEEP_LAST 42, AUTOMATIC liveliness, durations (0 s, 0 ns) = unspecified)."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 42
    deadline: tuple[int, int] = (0, 0)
    lifespan: tuple[int, int] = (0, 0)
    liveliness: int = AUTOMATIC
    lease: tuple[int, int] = (0, 0)


#: TRANSIENT_LOCAL, depth 1, reliable: a latched map (``:1:,1:,:,:,,``).
LATCHED: Final = Qos(durability=TRANSIENT_LOCAL, depth=1)
#: Best effort, depth 5: a sensor stream subscriber (``2::,5:,:,:,,``).
SENSOR: Final = Qos(reliability=BEST_EFFORT, depth=5)


def qos_string(qos: Qos) -> str:
    """rmw_zenoh's QoS chunk ``<rel>:<dur>:<hist>,<depth>:<dl_s>,<dl_ns>:<ls_s>,<ls_ns>:<liv>,<lease_s>,<lease_ns>``,
    every field equal to rmw_zenoh's default left empty."""
    d = Qos()

    def f(v: int, default: int) -> str:
        return "" if v == default else str(int(v))

    return ":".join([
        f(qos.reliability, d.reliability), f(qos.durability, d.durability),
        f"{f(qos.history, d.history)},{f(qos.depth, d.depth)}",
        f"{f(qos.deadline[0], d.deadline[0])},{f(qos.deadline[1], d.deadline[1])}",
        f"{f(qos.lifespan[0], d.lifespan[0])},{f(qos.lifespan[1], d.lifespan[1])}",
        f"{f(qos.liveliness, d.liveliness)},{f(qos.lease[0], d.lease[0])},{f(qos.lease[1], d.lease[1])}",
    ])


def parse_qos(s: str) -> Qos:
    """The inverse of :func:`qos_string` (empty fields take the defaults); DecodeError kind ``qos`` otherwise."""
    d = Qos()
    parts = s.split(":") if isinstance(s, str) else []
    groups = [p.split(",") for p in parts]
    if len(parts) != 6 or [len(g) for g in groups] != [1, 1, 2, 2, 2, 3]:
        raise DecodeError("liveliness.qos", "<rel>:<dur>:<hist>,<depth>:<s>,<ns>:<s>,<ns>:<liv>,<s>,<ns>", s, "qos")

    def n(v: str, default: int) -> int:
        if v == "":
            return default
        if not v.isdigit():
            raise DecodeError("liveliness.qos", "decimal fields", s, "qos")
        return int(v)

    (rel,), (dur,), (hist, depth), (dl_s, dl_ns), (ls_s, ls_ns), (liv, le_s, le_ns) = groups
    return Qos(n(rel, d.reliability), n(dur, d.durability), n(hist, d.history), n(depth, d.depth),
               (n(dl_s, 0), n(dl_ns, 0)), (n(ls_s, 0), n(ls_ns, 0)), n(liv, d.liveliness), (n(le_s, 0), n(le_ns, 0)))


def mangle(part: str) -> str:
    """A token part with each '/' written as '%'; an empty part (the root namespace) as ``"%"``."""
    return part.replace("/", "%") if part else "%"


def _check_ids(zid: str, *ids: int) -> None:
    if not isinstance(zid, str) or not _ZID.match(zid):
        raise ValueError(f"zenoh id {zid!r} is not 1-32 lower-case hex digits")
    if any(not isinstance(i, int) or isinstance(i, bool) or i < 0 for i in ids):
        raise ValueError(f"node and entity ids {ids} must be non-negative integers")


def _node_part(name: str) -> str:
    if not re.fullmatch(_NAME_TOKEN, name):
        raise ValueError(f"node name {name!r} is not a ROS name token")
    return name


def node_token(zid: str, nid: int, node: str, namespace: str = "/", enclave: str = "/", domain: int = 0) -> str:
    """A node's liveliness token ``@ros2_lv/<dom>/<zid>/<nid>/<nid>/NN/<enclave>/<ns>/<node>``."""
    _check_ids(zid, nid)
    ns = mangle(topic_name(namespace) if namespace not in ("", "/") else "/")
    return f"{ADMIN_SPACE}/{_domain(domain)}/{zid}/{nid}/{nid}/NN/{mangle(enclave)}/{ns}/{_node_part(node)}"


def endpoint_token(kind: EntityKind, zid: str, nid: int, eid: int, node: str, topic: str, ros_type: str,
                   qos: Qos, distro: Distro = DEFAULT_DISTRO, namespace: str = "/", enclave: str = "/",
                   domain: int = 0, type_hash_override: str | None = None) -> str:
    """A publisher (``MP``) or subscriber (``MS``) liveliness token:
    ``@ros2_lv/<dom>/<zid>/<nid>/<eid>/<kind>/<enclave>/<ns>/<node>/<topic>/<type>/<hash>/<qos>``,
    e.g. ``…/MP/%/%/tta_bridge/%tta%costmap/nav_msgs::msg::dds_::OccupancyGrid_/RIHS01_…/:1:,1:,:,:,,``.

    :param zid: the Zenoh session id (hex); ``nid``, ``eid``: the node's and the entity's ids.
    :raises ValueError: on a bad kind, id, name, type, distro or hash.
    """
    if kind not in ("MP", "MS"):
        raise ValueError(f"entity kind {kind!r} is not MP (publisher) or MS (subscriber)")
    _check_ids(zid, nid, eid)
    h = data_key(topic, ros_type, distro, domain, type_hash_override).rsplit("/", 1)[1]
    ns = mangle(topic_name(namespace) if namespace not in ("", "/") else "/")
    return (f"{ADMIN_SPACE}/{_domain(domain)}/{zid}/{nid}/{eid}/{kind}/{mangle(enclave)}/{ns}/{_node_part(node)}/"
            f"{mangle(topic_name(topic))}/{dds_type_name(ros_type)}/{h}/{qos_string(qos)}")


# --- attachments ------------------------------------------------------------------------------------

_COMPACT: Final = struct.Struct("<qqB")
_LABELS: Final = (b"sequence_number", b"source_timestamp", b"source_gid")


class Attachment(NamedTuple):
    """The attachment of an rmw_zenoh sample: sequence number, source timestamp [ns], 16-byte GID."""

    seq: int
    source_timestamp_ns: int
    gid: bytes


def _check_attachment(seq: int, t_ns: int, gid: bytes) -> None:
    if not all(isinstance(v, int) and -(1 << 63) <= v < (1 << 63) for v in (seq, t_ns)):
        raise ValueError(f"seq {seq!r} and t_ns {t_ns!r} must be int64")
    if not isinstance(gid, bytes | bytearray) or len(gid) != 16:
        raise ValueError(f"gid must be 16 bytes, got {gid!r}")


def encode_attachment(seq: int, t_ns: int, gid: bytes, legacy: bool = False) -> bytes:
    """The compact attachment ``struct.pack("<qqB", seq, t_ns, 16) + gid`` (33 bytes), or with
    ``legacy=True`` the string-labelled form of rmw_zenoh Humble 0.1.0-0.1.1 / Jazzy 0.2.0-0.2.3
    (zenoh-ext serialiser: each label and the GID prefixed by its LEB128 length, ints as ``<q``)."""
    _check_attachment(seq, t_ns, gid)
    if not legacy:
        return _COMPACT.pack(seq, t_ns, 16) + bytes(gid)
    sn, st, sg = (bytes([len(label)]) + label for label in _LABELS)
    return sn + struct.pack("<q", seq) + st + struct.pack("<q", t_ns) + sg + bytes([16]) + bytes(gid)


def decode_attachment(raw: bytes | bytearray | memoryview) -> Attachment:
    """Either attachment form -> :class:`Attachment`, the form detected from the bytes.

    :raises DecodeError: kind ``attachment`` for bytes that are neither form.
    """
    b = bytes(raw) if isinstance(raw, bytes | bytearray | memoryview) else b""
    if len(b) == _COMPACT.size + 16 and b[16] == 16:
        seq, t_ns, _ = _COMPACT.unpack_from(b)
        return Attachment(seq, t_ns, b[17:])
    values: list[int] = []
    pos = 0
    for label in _LABELS:
        if b[pos:pos + 1 + len(label)] != bytes([len(label)]) + label:
            raise DecodeError("attachment", "33 bytes <qqB+gid16, or the labelled form", b[:40].hex() or "0 bytes",
                              "attachment")
        pos += 1 + len(label)
        if label != b"source_gid":
            if len(b) < pos + 8:
                break
            values.append(struct.unpack_from("<q", b, pos)[0])
            pos += 8
    if len(values) != 2 or b[pos:pos + 1] != b"\x10" or len(b) != pos + 17:
        raise DecodeError("attachment", "labelled form ending in a 16-byte source_gid", f"{len(b)} bytes", "attachment")
    return Attachment(values[0], values[1], b[pos + 1:])
