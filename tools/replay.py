"""``tta replay BAG...``: play recorded ROS bags onto our keys through the ROS 2 bridge's own conversion;
``tta replay FILE.mcap``: play a ``tta record`` file back onto its keys.

ROS 1 (``.bag``) and ROS 2 (``.db3`` or ``.mcap`` files, rosbag2 folders) bags are read with
``rosbags.highlevel.AnyReader``; ROS 1 messages are migrated to ROS 2 CDR (rosbags' converter, the one
``rosbags-convert`` uses: Header.seq dropped). Each message on a topic of the bridge's settings
(``Ros2Settings``, env ``TTA_ROS2__*``: topics, namespace, frames, distro) goes through the bridge's
:class:`services.ros2.ingest.Ingest`, the TF tree filled from the bag's /tf and /tf_static, and our
PointCloud, Odometry and Image messages are published on our keys, so a bag recorded on a robot plays
with the configuration of the live bridge.

Timing: the bag's receive stamps, their differences divided by ``--rate`` (0 or ``--fast``: as fast as
possible); ``--loop`` starts the next pass one typical message gap after the last message of the previous
one. A cloud or image whose transform is not in the tree yet waits, as in the bridge, for ``tf_wait_s``,
counted in bag time, then takes TF's end samples within ``tf_tolerance_s`` or is rejected. Unknown topics
are skipped (counted, listed once at the end); a bad message is counted by reason and skipped (``type``:
another message type on a configured topic; ``ros1``: a ROS 1 message that does not convert). Each pass
of ``--loop`` starts with a fresh TF tree, filled again from the bag; ``--start`` skips bag time but not
the /tf_static before it.

A ``tta record`` MCAP file (msgpack channels with ``tta/`` schemas; docs/recording.md) plays without
conversion: every raw channel's payloads onto its key (``--robot``: renamed to ``tta/<robot>/``;
``--keys``: only these key expressions), at the pace of the log times (the messages' stamps) divided
by ``--rate``; its Foxglove channels are skipped. A file of a killed recorder plays up to its last
complete chunk.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

from common import keys
from common.errors import ConfigError, InvalidInput, TerrainError, TransformError
from common.messages import Message, encode
from common.ros2.convert import CloudData, ImageData
from common.settings import MessageLimits
from services.ros2.endpoints import Endpoint, inputs
from services.ros2.ingest import Ingest, convert_or_wait
from services.ros2.settings import Ros2Params, Ros2Settings
from services.runtime import check_size

Publish = Callable[[str, Message], None]


# --- timing (pure) ------------------------------------------------------------------------------


def loop_span_ns(stamps_ns: Sequence[int]) -> int:
    """Bag time of one pass for ``--loop``: first to last stamp plus the median gap between messages."""
    if len(stamps_ns) < 2:
        return 0
    gaps = [b - a for a, b in zip(stamps_ns, stamps_ns[1:], strict=False)]
    return int(stamps_ns[-1] - stamps_ns[0] + statistics.median(gaps))


def send_offset(stamp_ns: int, first_ns: int, rate: float, pass_index: int = 0, span_ns: int = 0) -> float:
    """When [s after the start of playback] a message of bag stamp ``stamp_ns`` is sent in pass
    ``pass_index``: ``(pass_index * span_ns + stamp_ns - first_ns) / rate``; rate 0: at once."""
    if rate <= 0:
        return 0.0
    return (pass_index * span_ns + stamp_ns - first_ns) / 1e9 / rate


def schedule(stamps_ns: Sequence[int], rate: float, passes: int = 1) -> list[float]:
    """The send offsets [s] of every message of ``passes`` passes over a bag with these (sorted) stamps."""
    if not stamps_ns:
        return []
    span = loop_span_ns(stamps_ns)
    return [send_offset(s, stamps_ns[0], rate, k, span) for k in range(passes) for s in stamps_ns]


# --- conversion (the bridge's Ingest, bag time instead of wall time) -----------------------------


@dataclass
class Stats:
    read: int = 0
    published: Counter[str] = field(default_factory=Counter)
    skipped: Counter[str] = field(default_factory=Counter)
    rejected: Counter[str] = field(default_factory=Counter)
    tf_tolerance_used: int = 0

    def summary(self) -> str:
        pub = ", ".join(f"{k} {v}" for k, v in sorted(self.published.items())) or "none"
        rej = ", ".join(f"{k} {v}" for k, v in sorted(self.rejected.items()))
        skipped = sum(self.skipped.values())
        line = (f"replay: read {self.read}, published {sum(self.published.values())} ({pub}), skipped {skipped}, "
                f"rejected {sum(self.rejected.values())}" + (f" ({rej})" if rej else ""))
        if self.skipped:
            line += "; skipped topics: " + ", ".join(f"{k} ({v})" for k, v in sorted(self.skipped.items()))
        return line


@dataclass
class _Waiting:
    endpoint: Endpoint
    data: CloudData | ImageData
    since_ns: int


class Converter:
    """Bag messages -> our messages, by the bridge's endpoints and Ingest; ``publish(key, message)``."""

    def __init__(self, p: Ros2Params, robot: str, publish: Publish, stats: Stats | None = None,
                 limits: MessageLimits | None = None) -> None:
        self.p, self.robot, self.publish = p, robot, publish
        self.stats = stats if stats is not None else Stats()
        self.limits = limits or MessageLimits()
        self.by_topic: dict[str, Endpoint] = {e.topic: e for e in inputs(p)}
        self.reset()

    def reset(self) -> None:
        """A fresh TF tree and camera state (a new pass of ``--loop``)."""
        self.ingest = Ingest(self.p)
        self.waiting: dict[str, _Waiting] = {}

    def _reject(self, e: BaseException) -> None:
        self.stats.rejected[str(getattr(e, "kind", None) or type(e).__name__)] += 1

    def feed(self, topic: str, raw: bytes, bag_ns: int) -> None:
        """One CDR payload of ``topic`` received at bag time ``bag_ns``; never raises for a bad message."""
        e = self.by_topic.get(topic)
        if e is None:
            self.stats.skipped[topic] += 1
            return
        try:
            self._on_input(e, raw, bag_ns)
        except Exception as err:  # a bad message is counted and skipped, never fatal
            self._reject(err)
        if self.waiting:
            self._retry(bag_ns, final=False)

    def finish(self) -> None:
        """End of a pass: the waiting messages get their last try."""
        self._retry(0, final=True)

    def _on_input(self, e: Endpoint, raw: bytes, bag_ns: int) -> None:
        ing = self.ingest
        if e.role in ("tf", "tf_static"):
            ing.tf_message(raw, e.role == "tf_static")
        elif e.role == "odom":
            self._out(keys.odom(self.robot), ing.odometry(raw), "odometry")
        elif e.role == "camera_info":
            ing.camera_info(raw, e.name)
        elif e.role == "depth":
            ing.depth(raw, e.name)
        elif e.role == "lidar":
            self._place(e, ing.cloud(raw), bag_ns)
        else:
            self._place(e, ing.color(raw, e.name), bag_ns)

    def _place(self, e: Endpoint, data: CloudData | ImageData, bag_ns: int) -> None:
        wait = self.p.tf_wait_s > 0
        try:
            self._convert(e, data, strict=wait)
        except TransformError:
            if not wait:
                raise
            if e.topic in self.waiting:
                self.stats.rejected["superseded"] += 1
            self.waiting[e.topic] = _Waiting(e, data, bag_ns)

    def _convert(self, e: Endpoint, data: CloudData | ImageData, strict: bool) -> None:
        if isinstance(data, CloudData):
            self._out(keys.lidar(self.robot, e.name), self.ingest.point_cloud(data, e.name, strict), "points")
            return
        image, _ = self.ingest.image(data, e.name, strict)
        check_size(image, self.limits)
        self._out(keys.camera_image(self.robot, e.name), image, "images")

    def _retry(self, bag_ns: int, final: bool) -> None:
        for topic, w in list(self.waiting.items()):
            expired = final or bag_ns - w.since_ns >= self.p.tf_wait_s * 1e9
            try:
                if convert_or_wait(partial(self._convert, w.endpoint, w.data), expired):
                    self.stats.tf_tolerance_used += 1
            except TransformError as err:
                if expired:
                    del self.waiting[topic]
                    self._reject(err)
            except Exception as err:
                del self.waiting[topic]
                self._reject(err)
            else:
                del self.waiting[topic]

    def _out(self, key: str, msg: Message, kind: str) -> None:
        self.publish(key, msg)
        self.stats.published[kind] += 1


# --- bags ---------------------------------------------------------------------------------------


def _bag_path(path: Path) -> Path:
    """A rosbag2 storage file inside its folder (metadata.yaml beside it) -> the folder."""
    if path.is_file() and path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return path.parent
    return path


@dataclass(frozen=True)
class BagMessage:
    """One message of a bag: topic, receive stamp [ns], the ROS 2 CDR bytes (None: not convertible)."""

    topic: str
    stamp_ns: int
    raw: bytes | None
    error: str = ""


class Bag:
    """Bags opened with AnyReader: their messages in time order as ROS 2 CDR of ``distro``."""

    def __init__(self, paths: Sequence[Path], distro: str) -> None:
        try:
            from rosbags.highlevel import AnyReader, AnyReaderError
        except ImportError as e:
            raise ConfigError("replaying ROS bags needs rosbags (pip install 'tta[ros2]')") from e
        from common.ros2.typestore import check_distro, typestore

        self.dst = typestore(check_distro(distro))
        try:
            self.reader = AnyReader([_bag_path(p) for p in paths], default_typestore=self.dst)
            self.reader.open()
        except (AnyReaderError, ValueError, OSError) as e:
            raise InvalidInput(", ".join(map(str, paths)), f"rosbags cannot open it ({e})", "format") from e
        self._converters: dict[str, Callable[[bytes], bytes]] = {}
        self._cache: dict[str, object] = {}

    @property
    def start_ns(self) -> int:
        return int(self.reader.start_time)

    def close(self) -> None:
        self.reader.close()

    def ros2_type(self, msgtype: str) -> str:
        """The ROS 2 name of a bag's message type (ROS 1's ``tf/tfMessage`` is tf2_msgs' TFMessage)."""
        if self.reader.is2:
            return msgtype
        from rosbags.convert.converter import STATIC_MSGTYPE_RENAMES

        return str(STATIC_MSGTYPE_RENAMES.get(msgtype, msgtype))

    def _to_cdr(self, msgtype: str, raw: bytes) -> bytes:
        if self.reader.is2:
            return bytes(raw)
        conv = self._converters.get(msgtype)
        if conv is None:
            from rosbags.convert.converter import generate_message_converter

            fn = generate_message_converter(self.reader.typestore, self.dst, msgtype, self.ros2_type(msgtype),
                                            self._cache, src_is2=False, dst_is2=True)
            conv = self._converters[msgtype] = lambda b: bytes(fn(b))
        return conv(raw)

    def messages(self, topics: dict[str, str] | None = None) -> Iterator[BagMessage]:
        """Every message in receive-time order (``topics``: topic -> ROS 2 type, CDR only for these; the
        others come with ``raw`` None and error ``topic``, another type on such a topic with ``type``)."""
        for conn, stamp, raw in self.reader.messages():
            if topics is not None and conn.topic not in topics:
                yield BagMessage(conn.topic, int(stamp), None, "topic")
                continue
            if topics is not None and self.ros2_type(conn.msgtype) != topics[conn.topic]:
                yield BagMessage(conn.topic, int(stamp), None, "type")
                continue
            try:
                yield BagMessage(conn.topic, int(stamp), self._to_cdr(conn.msgtype, raw))
            except Exception as e:  # a ROS 1 message that does not parse: a bad message, not a bad bag
                yield BagMessage(conn.topic, int(stamp), None, f"ros1:{type(e).__name__}")


# --- playback -----------------------------------------------------------------------------------


def play(bag_paths: Sequence[Path], p: Ros2Params, robot: str, publish: Publish, *, rate: float = 1.0,
         loop: bool = False, passes: int | None = None, start_s: float = 0.0, duration_s: float | None = None,
         limits: MessageLimits | None = None, sleep: Callable[[float], None] = time.sleep,
         clock: Callable[[], float] = time.monotonic, stats: Stats | None = None) -> Stats:
    """Play the bags once (``loop``: until interrupted, or ``passes`` times) and return the counts
    (into ``stats`` when given, so an interrupted playback still has them)."""
    stats = stats if stats is not None else Stats()
    conv = Converter(p, robot, publish, stats, limits)
    bag = Bag(bag_paths, p.distro)
    try:
        first = bag.start_ns + int(start_s * 1e9)
        stop = None if duration_s is None else first + int(duration_s * 1e9)
        static = {e.topic for e in conv.by_topic.values() if e.role == "tf_static"}
        stamps: list[int] = []
        t0 = clock()
        span = 0
        k = 0
        while True:
            conv.reset()
            for m in bag.messages({t: e.ros_type for t, e in conv.by_topic.items()}):
                in_window = m.stamp_ns >= first and (stop is None or m.stamp_ns <= stop)
                if not in_window:
                    if m.topic in static and m.raw is not None and m.stamp_ns < first:
                        conv.feed(m.topic, m.raw, m.stamp_ns)  # the static tree holds before --start too
                    continue
                if k == 0:
                    stamps.append(m.stamp_ns)
                stats.read += 1
                wait = t0 + send_offset(m.stamp_ns, first, rate, k, span) - clock()
                if wait > 0:
                    sleep(wait)
                if m.raw is None:
                    if m.error == "topic":
                        stats.skipped[m.topic] += 1
                    else:
                        stats.rejected[m.error.split(":")[0]] += 1
                    continue
                conv.feed(m.topic, m.raw, m.stamp_ns)
            conv.finish()
            if k == 0:
                span = loop_span_ns(stamps)
            k += 1
            if not loop or (passes is not None and k >= passes) or not stamps:
                break
    finally:
        bag.close()
    return stats


# --- our own recordings (tta record) -------------------------------------------------------------


def renamed(key: str, robot: str | None) -> str:
    """``tta/<recorded robot>/<rest>`` -> ``tta/<robot>/<rest>`` (``robot`` None: unchanged).

    :raises ValueError: for a key outside ``tta/<robot>/``.
    """
    parts = key.split("/", 2)
    if len(parts) < 3 or parts[0] != keys.PREFIX:
        raise ValueError(f"{key!r} is not a tta/<robot>/... key")
    return key if robot is None else f"{keys.root(robot)}/{parts[2]}"


def play_recording(path: Path, publish: Callable[[str, bytes], None], *, robot: str | None = None,
                   rate: float = 1.0, loop: bool = False, passes: int | None = None,
                   select: Callable[[str], bool] | None = None, start_s: float = 0.0,
                   duration_s: float | None = None, sleep: Callable[[float], None] = time.sleep,
                   clock: Callable[[], float] = time.monotonic, stats: Stats | None = None) -> Stats:
    """Play a ``tta record`` file: each msgpack channel's payloads, unchanged, onto its key (renamed to
    ``robot``), in log-time order at the recorded pace divided by ``rate``; the Foxglove (protobuf)
    channels and the keys ``select`` refuses are skipped (counted by topic). ``publish(key, payload)``.
    A file cut short by a killed recorder plays up to its last complete chunk."""
    from tools.record import MSGPACK, SCHEMA_PREFIX, read_messages

    stats = stats if stats is not None else Stats()
    stamps: list[int] = []
    first: int | None = None
    span = 0
    k = 0
    t0 = clock()
    while True:
        for r in read_messages(path):
            ours = r.encoding == MSGPACK and (r.schema.startswith(SCHEMA_PREFIX) or not r.schema)
            if not ours or (select is not None and not select(r.topic)):
                if k == 0:
                    stats.skipped[r.topic] += 1
                continue
            if first is None:
                first = r.log_time_ns + int(start_s * 1e9)
            if r.log_time_ns < first or (duration_s is not None and r.log_time_ns > first + duration_s * 1e9):
                continue
            if k == 0:
                stamps.append(r.log_time_ns)
            stats.read += 1
            try:
                key = renamed(r.topic, robot)
            except ValueError:
                stats.rejected["key"] += 1
                continue
            wait = t0 + send_offset(r.log_time_ns, first, rate, k, span) - clock()
            if wait > 0:
                sleep(wait)
            publish(key, r.data)
            stats.published[r.schema.removeprefix(SCHEMA_PREFIX) or "unknown"] += 1
        if k == 0:
            span = loop_span_ns(stamps)
        k += 1
        if not loop or (passes is not None and k >= passes) or not stamps:
            break
    return stats


def _is_recording(path: Path) -> bool:
    if path.suffix != ".mcap" or not path.is_file() or _bag_path(path) != path:
        return False
    try:
        from tools.record import is_recording
    except ImportError:  # no mcap: it can only be a rosbag2 file
        return False
    return is_recording(path)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="tta replay", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bags", nargs="+", type=Path, metavar="BAG",
                    help=".bag, .db3, .mcap or a rosbag2 folder; or one MCAP file of tta record")
    ap.add_argument("--rate", type=float, default=1.0, help="playback speed factor (0: as fast as possible)")
    ap.add_argument("--fast", action="store_true", help="as fast as possible (same as --rate 0)")
    ap.add_argument("--loop", action="store_true", help="repeat until interrupted")
    ap.add_argument("--robot", help="robot name, the key prefix tta/<robot>/ (default TTA_ROBOT or 'robot'; "
                    "a tta record file: the recorded keys unless given)")
    ap.add_argument("--keys", nargs="+", metavar="KEYEXPR",
                    help="a tta record file: play only the recorded keys these key expressions include")
    ap.add_argument("--router", help="Zenoh router endpoint to connect to (default TTA_ZENOH__CONNECT)")
    ap.add_argument("--start", type=float, default=0.0, metavar="S", help="skip the first S seconds of the bag")
    ap.add_argument("--duration", type=float, metavar="S", help="play only S seconds")
    a = ap.parse_args(argv)
    if a.rate < 0:
        ap.error("--rate must be >= 0")
    settings = Ros2Settings()
    zs = settings.zenoh
    if a.router:
        zs = zs.model_copy(update={"mode": "client", "connect": [a.router], "listen": []})
    robot = a.robot or settings.robot
    from common.transport import open_session, publisher

    missing = [str(b) for b in a.bags if not b.exists()]
    if missing:
        ap.error(f"no such bag: {', '.join(missing)}")
    try:
        session = open_session(zs)
    except Exception as e:  # zenoh.ZError: no router at the endpoint
        sys.stderr.write(f"tta replay: cannot join Zenoh at {zs.connect} ({e})\n")
        return 1
    pubs: dict[str, Any] = {}

    def publish(key: str, msg: Message) -> None:
        pub = pubs.get(key)
        if pub is None:
            pub = pubs[key] = publisher(session, key, drop=False)
        pub.put(encode(msg))

    raw_pubs: dict[str, Any] = {}

    def publish_raw(key: str, payload: bytes) -> None:
        pub = raw_pubs.get(key)
        if pub is None:
            pub = raw_pubs[key] = publisher(session, key, drop=False)
        pub.put(payload)

    select = None
    if a.keys:
        import zenoh

        exprs = [zenoh.KeyExpr(e) for e in a.keys]

        def select(key: str) -> bool:
            return any(e.includes(zenoh.KeyExpr(key)) for e in exprs)

    stats = Stats()
    try:
        if len(a.bags) == 1 and _is_recording(a.bags[0]):
            play_recording(a.bags[0], publish_raw, robot=a.robot, rate=0.0 if a.fast else a.rate, loop=a.loop,
                           select=select, start_s=a.start, duration_s=a.duration, stats=stats)
        else:
            play(a.bags, settings.ros2, robot, publish, rate=0.0 if a.fast else a.rate, loop=a.loop,
                 start_s=a.start, duration_s=a.duration, limits=settings.limits, stats=stats)
    except TerrainError as e:
        sys.stderr.write(f"tta replay: {e}\n")
        return 1
    except KeyboardInterrupt:
        pass
    finally:
        for pub in [*pubs.values(), *raw_pubs.values()]:
            pub.undeclare()
        session.close()
    sys.stdout.write(stats.summary() + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
