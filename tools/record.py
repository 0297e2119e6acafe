"""``tta record OUT.mcap``: every message on our keys into an MCAP file, raw and as Foxglove schemas.

File layout (docs/recording.md):

- **Raw channels**: one channel per Zenoh key (topic = the key, e.g. ``tta/robot/map/fused``), message
  encoding ``msgpack``, the payload exactly as it travelled. Its schema record is named after the
  payload's own schema (``tta/GridMap``) with schema encoding ``""`` and empty data: MCAP's
  "self-describing" schema encoding (the spec appendix: for a self-describing message encoding such as
  json, ``name`` may be anything, ``data`` must be empty). Our msgpack maps carry their own schema and
  version, so there is no schema language to point to; a JSON Schema would describe a JSON-shaped
  msgpack map but not our typed binary arrays. A key whose messages change schema gets one channel per
  (key, schema) pair; a payload that is not even a msgpack map with a schema goes to the key's channel
  without schema (schema id 0).
- **Foxglove channels** (unless ``--no-foxglove``): what :class:`common.foxglove.view.View` makes of
  each message (``/tta/map/fused`` as ``foxglove.Grid``, ``/tf``, ``/tta/health``, clouds, images),
  message encoding ``protobuf``, schema encoding ``protobuf`` with the FileDescriptorSet of
  :func:`common.foxglove.convert.schema`.
- **Times**: log time = the message's ``stamp_ns``; publish time = when the recorder received it
  (wall clock, ns). Log times are kept monotonic per topic: a stamp older than the last log time on
  its topic is written with that last log time (clamped, counted as ``reordered``); the payload keeps
  its own stamp. A payload without a readable stamp takes the last log time of its key, or its receive
  time when it is the key's first. A Foxglove message takes the log time of the message it was made
  from, clamped the same way on its own topic. (Monotonic per topic, so also per channel where a key
  has channels of several schemas.)
- **Chunks**: zstd-compressed (level :data:`ZSTD_LEVEL`) chunks of ``chunk_size`` bytes, closed also
  after ``chunk_max_s``; each closed chunk is flushed to the OS at once and fsynced at most
  ``fsync_period_s`` later (default 1 s; a closed chunk waiting for its fsync is synced by the next
  chunk or the idle writer), so a recorder killed at any moment leaves a file that reads up to its
  last complete chunk with a streaming reader (:func:`read_messages` does that). The summary
  and index come only with a clean exit.

Subscriber callbacks only copy the payload into a bounded queue (:class:`Recorder`); one thread
decodes and converts, a second runs the MCAP writer. A full queue drops the message (counted); an
undecodable payload is recorded raw and counted.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import struct
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any

import mcap.writer
import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from common import keys
from common import layers as L
from common.errors import DecodeError
from common.foxglove.view import DISPLAY_LAYERS
from common.messages import Message as TtaMessage
from common.messages import decode_any, unpack

log = logging.getLogger(__name__)

MSGPACK = "msgpack"
PROTOBUF = "protobuf"
#: MCAP's schema encoding for self-describing messages: the schema record names the type, no data.
SELF_DESCRIBING = ""
LIBRARY = "tta record"
SCHEMA_PREFIX = "tta/"

Clock = Callable[[], int]
#: What mcap's readers raise on a file cut short (or not MCAP at all): a missing footer, a partial
#: record, a chunk whose compressed bytes end early or fail their CRC.
CUT_SHORT = (McapError, struct.error, ValueError, EOFError, zstandard.ZstdError)


# --- log times (pure) ----------------------------------------------------------------------------


@dataclass
class LogTimes:
    """Monotonic log times per topic (so per channel too, where a key has several schemas): a stamp
    older than the topic's last log time is clamped to it."""

    last: dict[str, int] = field(default_factory=dict)

    def next(self, channel: str, stamp_ns: int | None, recv_ns: int) -> tuple[int, bool]:
        """(log time, whether the stamp was clamped) of a message on topic ``channel``; ``stamp_ns``
        None: the topic's last log time, or ``recv_ns`` for a new topic."""
        prev = self.last.get(channel)
        want = stamp_ns if stamp_ns is not None and stamp_ns >= 0 else (prev if prev is not None else recv_ns)
        t, clamped = (prev, True) if prev is not None and want < prev else (want, False)
        self.last[channel] = t
        return t, clamped


def header_of(payload: bytes) -> tuple[str | None, int | None]:
    """(schema name, stamp_ns) read from a payload without checking the rest; None where absent."""
    try:
        m = unpack(payload)
    except DecodeError:
        return None, None
    if not isinstance(m, dict):
        return None, None
    schema, stamp = m.get("schema"), m.get("stamp_ns")
    return (schema if isinstance(schema, str) and schema else None,
            stamp if isinstance(stamp, int) and not isinstance(stamp, bool) else None)


# --- statistics ----------------------------------------------------------------------------------


@dataclass
class KeyStats:
    messages: int = 0
    bytes: int = 0
    undecodable: int = 0
    reordered: int = 0


@dataclass
class RecordStats:
    """What a recording took in: per key, the Foxglove channels, drops, errors."""

    keys: dict[str, KeyStats] = field(default_factory=dict)
    foxglove: Counter[str] = field(default_factory=Counter)
    foxglove_errors: Counter[str] = field(default_factory=Counter)
    foxglove_reordered: int = 0
    dropped: int = 0
    dropped_bytes: int = 0
    chunks: int = 0
    queue_peak_bytes: int = 0
    writer_cpu_s: float = 0.0
    drain_s: float = 0.0

    def key(self, k: str) -> KeyStats:
        s = self.keys.get(k)
        if s is None:
            s = self.keys[k] = KeyStats()
        return s

    def as_dict(self) -> dict[str, Any]:
        return {"keys": {k: vars(v) for k, v in sorted(self.keys.items())}, "foxglove": dict(self.foxglove),
                "foxglove_errors": dict(self.foxglove_errors), "foxglove_reordered": self.foxglove_reordered,
                "dropped": self.dropped, "dropped_bytes": self.dropped_bytes, "chunks": self.chunks,
                "queue_peak_bytes": self.queue_peak_bytes, "writer_cpu_s": round(self.writer_cpu_s, 3),
                "drain_s": round(self.drain_s, 3),
                "messages": sum(v.messages for v in self.keys.values()),
                "undecodable": sum(v.undecodable for v in self.keys.values())}

    def summary(self) -> str:
        lines = [f"{k}: {v.messages} messages, {v.bytes} bytes"
                 + (f", {v.undecodable} undecodable" if v.undecodable else "")
                 + (f", {v.reordered} reordered" if v.reordered else "") for k, v in sorted(self.keys.items())]
        d = self.as_dict()
        lines.append(f"record: {d['messages']} messages on {len(self.keys)} keys, {sum(self.foxglove.values())} "
                     f"Foxglove messages, dropped {self.dropped}, undecodable {d['undecodable']}, "
                     f"{self.chunks} chunks; writer CPU {self.writer_cpu_s:.1f} s, queue peak "
                     f"{self.queue_peak_bytes / 2**20:.0f} MiB, drained in {self.drain_s:.1f} s"
                     + (f", Foxglove errors {dict(self.foxglove_errors)}" if self.foxglove_errors else ""))
        return "\n".join(lines)


# --- the file ------------------------------------------------------------------------------------

#: Our default zstd level. mcap's writer compresses every chunk with ``zstandard.compress``, the library's
#: default level 3, which runs at ~85 MB/s on our float maps on this machine; level 1 runs ~2.7x as fast
#: and its files are ~3 % larger (docs/recording.md).
ZSTD_LEVEL = 1
#: The fastest level we accept (zstd's negative levels trade ratio for speed).
ZSTD_FASTEST = -7


class _ZstdAtLevel:
    """Stands in for the ``zstandard`` module inside ``mcap.writer`` (which offers no level): its
    ``compress`` at :attr:`level`, one compressor per thread (a ZstdCompressor is not thread-safe)."""

    def __init__(self, level: int) -> None:
        self.level = level
        self._local = threading.local()

    def compress(self, data: bytes) -> bytes:
        loc = self._local
        if getattr(loc, "level", None) != self.level:
            loc.compressor, loc.level = zstandard.ZstdCompressor(level=self.level), self.level
        out: bytes = loc.compressor.compress(data)
        return out


_ZSTD = _ZstdAtLevel(ZSTD_LEVEL)


def set_zstd_level(level: int) -> None:
    """The zstd level of every MCAP chunk this process writes from now on (process-wide, as mcap's
    writer reads one module attribute)."""
    if not ZSTD_FASTEST <= level <= zstandard.MAX_COMPRESSION_LEVEL:
        raise ValueError(f"zstd level {level} outside [{ZSTD_FASTEST}, {zstandard.MAX_COMPRESSION_LEVEL}]")
    _ZSTD.level = level
    mcap.writer.zstandard = _ZSTD  # type: ignore[assignment,attr-defined]


class _SyncedFile:
    """The output file; remembers whether the MCAP writer wrote to it (it only does so per chunk)."""

    def __init__(self, f: IO[bytes]) -> None:
        self.f = f
        self.dirty = False
        self.unsynced = False

    def write(self, b: bytes) -> int:
        self.dirty = True
        return self.f.write(b)

    def tell(self) -> int:
        return self.f.tell()

    def flush(self) -> None:
        self.f.flush()

    def sync(self, fsync: bool) -> None:
        self.f.flush()
        if fsync:
            os.fsync(self.f.fileno())
        self.dirty = False
        self.unsynced = not fsync


@dataclass(frozen=True)
class Out:
    """One MCAP message to write: its topic, its schema (ours by name, or a Foxglove protobuf class),
    log and publish times, the bytes."""

    topic: str
    #: raw: ``tta/<Schema>`` or None (no schema); Foxglove: ``/<full protobuf name>``, the channel key
    schema: str | None
    proto: Any
    log_ns: int
    data: bytes
    recv_ns: int


class McapSink:
    """Writes our messages (raw, and through the Foxglove view) into one MCAP file, in two steps that
    may run in two threads: :meth:`prepare` (decode, log times, Foxglove conversion) and :meth:`emit`
    (the MCAP writer); :meth:`write` does both. Each step is called by one thread at a time.

    :param chunk_size: a chunk is closed past this many uncompressed bytes.
    :param chunk_max_s: ... or when it has been open this long, so a quiet recording still reaches the disk.
    :param fsync: fsync closed chunks (False: flushed to the OS only, which survives a killed process
        but not a power cut).
    :param fsync_period_s: at most one fsync this often (a chunk is flushed to the OS when it closes).
    :param zstd_level: the chunks' zstd level (:func:`set_zstd_level`: process-wide).
    :param foxglove_layers: the map layers of the Foxglove Grid channels (None: all; the raw channel
        always has every layer).
    """

    def __init__(self, out: IO[bytes], *, foxglove: bool = True, chunk_size: int = 4 * 1024 * 1024,
                 chunk_max_s: float = 1.0, fsync: bool = True, fsync_period_s: float = 1.0,
                 stats: RecordStats | None = None, zstd_level: int = ZSTD_LEVEL,
                 foxglove_layers: Sequence[str] | None = DISPLAY_LAYERS,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        set_zstd_level(zstd_level)
        self.file = _SyncedFile(out)
        self.writer = Writer(self.file, chunk_size=chunk_size, compression=CompressionType.ZSTD)  # type: ignore[arg-type]
        self.writer.start(profile="", library=LIBRARY)
        self.fsync, self.fsync_period_s, self.chunk_max_s, self._monotonic = fsync, fsync_period_s, chunk_max_s, \
            monotonic
        self.file.sync(fsync)
        self._synced_s = monotonic()
        self.stats = stats if stats is not None else RecordStats()
        self.view: Any = None
        if foxglove:
            from common.foxglove.view import View

            self.view = View(layers=None if foxglove_layers is None else tuple(foxglove_layers))
        self._schemas: dict[tuple[str, str], int] = {}
        self._channels: dict[tuple[str, str | None], int] = {}
        self._times = LogTimes()
        self._pending = 0
        self._chunk_opened_s = monotonic()
        self._closed = False

    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = self._schemas.get((name, encoding))
        if sid is None:
            sid = self._schemas[(name, encoding)] = self.writer.register_schema(name, encoding, data)
        return sid

    def _channel(self, o: Out) -> int:
        cid = self._channels.get((o.topic, o.schema))
        if cid is None:
            if o.proto is not None:
                from common.foxglove.convert import schema

                name, data = schema(o.proto)
                sid = self._schema(name, PROTOBUF, data)
            else:
                sid = 0 if o.schema is None else self._schema(o.schema, SELF_DESCRIBING, b"")
            cid = self._channels[(o.topic, o.schema)] = self.writer.register_channel(
                o.topic, PROTOBUF if o.proto is not None else MSGPACK, sid)
        return cid

    def prepare(self, key: str, payload: bytes, recv_ns: int) -> list[Out]:
        """The MCAP messages of one sample as received: its raw copy, then its Foxglove messages.
        Never raises for a bad payload (it is written raw and counted). Called by one thread at a time,
        in arrival order (it keeps the log times)."""
        ks = self.stats.key(key)
        msg: TtaMessage | None = None
        try:
            msg = decode_any(payload)
            schema: str | None = SCHEMA_PREFIX + msg.SCHEMA
            stamp: int | None = msg.stamp_ns
        except DecodeError:
            ks.undecodable += 1
            schema, stamp = header_of(payload)
        t, clamped = self._times.next(key, stamp, recv_ns)
        ks.reordered += clamped
        ks.messages += 1
        ks.bytes += len(payload)
        out = [Out(key, schema, None, t, payload, recv_ns)]
        if msg is not None and self.view is not None:
            out += self._foxglove(key, msg, t, recv_ns)
        return out

    def _foxglove(self, key: str, msg: TtaMessage, log_ns: int, recv_ns: int) -> list[Out]:
        try:
            made = self.view.add(key, msg)
        except Exception as e:  # a message the view cannot convert: counted, the raw copy is written
            self.stats.foxglove_errors[type(e).__name__] += 1
            return []
        out = []
        for topic, proto in made:
            t, clamped = self._times.next(topic, log_ns, recv_ns)
            self.stats.foxglove_reordered += clamped
            self.stats.foxglove[topic] += 1
            cls = type(proto)
            out.append(Out(topic, "/" + cls.DESCRIPTOR.full_name, cls, t, proto.SerializeToString(), recv_ns))
        return out

    def emit(self, out: Sequence[Out]) -> None:
        """Write what :meth:`prepare` made (the MCAP writer's side: chunks, compression, the file)."""
        for o in out:
            self._add(self._channel(o), o.log_ns, o.data, o.recv_ns)
        self.tick()

    def write(self, key: str, payload: bytes, recv_ns: int) -> None:
        """One sample as received, prepared and written in the calling thread."""
        self.emit(self.prepare(key, payload, recv_ns))

    def _add(self, cid: int, log_ns: int, data: bytes, recv_ns: int) -> None:
        self.writer.add_message(cid, log_time=log_ns, data=data, publish_time=recv_ns)
        self._pending += 1
        if self.file.dirty:  # the writer closed a chunk, this message in it
            self._chunk_done()

    def _chunk_done(self) -> None:
        now = self._monotonic()
        self._sync(now)
        self.stats.chunks += 1
        self._pending = 0
        self._chunk_opened_s = now

    def _sync(self, now: float, force: bool = False) -> None:
        """Flush to the OS; fsync when due (``force``: now)."""
        due = self.fsync and (force or now - self._synced_s >= self.fsync_period_s)
        self.file.sync(due)
        if due:
            self._synced_s = now

    def tick(self) -> None:
        """Close a chunk that has been open too long, fsync a closed one that waits for it (the writer
        thread calls this after each message and while idle)."""
        now = self._monotonic()
        if self._pending and now - self._chunk_opened_s >= self.chunk_max_s:
            self.writer.flush()  # type: ignore[no-untyped-call]
            self._chunk_done()
        elif self.file.unsynced and self.fsync and now - self._synced_s >= self.fsync_period_s:
            self._sync(now)

    def close(self) -> None:
        """The last chunk, the summary and the index; the file is complete after this."""
        if self._closed:
            return
        self._closed = True
        if self._pending:
            self.stats.chunks += 1
        self.writer.finish()  # type: ignore[no-untyped-call]
        self._sync(self._monotonic(), force=True)


# --- the queues and the writer threads -----------------------------------------------------------


class _Bounded:
    """A FIFO of items with a size, bounded by their total size; closed: takes nothing more."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._q: deque[tuple[Any, int]] = deque()
        self.bytes = 0
        self.peak_bytes = 0
        self.closed = False
        self.cond = threading.Condition()

    def put(self, item: Any, size: int, block: bool) -> bool:
        """Append; when it does not fit: False at once (``block`` False), or wait for room (an item
        larger than the bound waits for an empty queue). False once closed."""
        with self.cond:
            while not self.closed and self.bytes + size > self.max_bytes:
                if not block:
                    return False
                if not self._q:
                    break
                self.cond.wait(0.2)
            if self.closed:
                return False
            self._q.append((item, size))
            self.bytes += size
            self.peak_bytes = max(self.peak_bytes, self.bytes)
            self.cond.notify_all()
            return True

    def get(self, timeout_s: float) -> tuple[Any, bool]:
        """(item, True), or (None, False) after ``timeout_s`` with nothing, or at once when closed and empty."""
        with self.cond:
            if not self._q and not self.closed:
                self.cond.wait(timeout_s)
            if not self._q:
                return None, False
            item, size = self._q.popleft()
            self.bytes -= size
            self.cond.notify_all()
            return item, True

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify_all()

    def done(self) -> bool:
        with self.cond:
            return self.closed and not self._q


class Recorder:
    """Subscriber side: :meth:`offer` never blocks. Two threads drain it into a :class:`McapSink`: one
    prepares (decodes, converts to Foxglove), one writes (the MCAP writer: its zstd compression and the
    file writes release the GIL, so they run beside the next message's decoding).

    :param max_queue_bytes: received payload bytes waiting at most; a sample that does not fit is
        dropped (counted). Prepared messages wait in a second queue of at most ``max_prepared_bytes``;
        when it is full the preparing thread waits, so a slow disk or compressor fills the first queue.
    """

    def __init__(self, sink: McapSink, max_queue_bytes: int = 512 * 1024 * 1024,
                 wall_ns: Clock = time.time_ns, max_prepared_bytes: int = 64 * 1024 * 1024) -> None:
        self.sink, self.stats, self.wall_ns = sink, sink.stats, wall_ns
        self._in = _Bounded(max_queue_bytes)
        self._out = _Bounded(max_prepared_bytes)
        self.error: BaseException | None = None
        self._cpu = {"prepare": 0.0, "write": 0.0}
        self._threads = [threading.Thread(target=self._prepare, name="record-prepare", daemon=True),
                         threading.Thread(target=self._write, name="record-write", daemon=True)]

    def start(self) -> Recorder:
        for t in self._threads:
            t.start()
        return self

    def offer(self, key: str, payload: bytes) -> bool:
        """Queue one sample (from a subscriber callback); False when it was dropped."""
        recv = self.wall_ns()
        if not self._in.put((key, payload, recv), len(payload), block=False):
            with self._in.cond:
                self.stats.dropped += 1
                self.stats.dropped_bytes += len(payload)
            return False
        self.stats.queue_peak_bytes = self._in.peak_bytes
        return True

    def _fail(self, e: BaseException) -> None:
        """A write that failed (disk full): kept, reported by close(); both queues stop."""
        self._in.close()  # first: once ``error`` is seen, nothing more is taken
        self._out.close()
        if self.error is None:
            self.error = e
            log.error("recording stopped: %s", e)

    def _prepare(self) -> None:
        try:
            while not self._in.done() and self.error is None:
                item, ok = self._in.get(0.2)
                if ok:
                    out = self.sink.prepare(*item)
                    self._out.put(out, sum(len(o.data) for o in out), block=True)
                self._cpu["prepare"] = time.thread_time()
                self.stats.writer_cpu_s = sum(self._cpu.values())
        except Exception as e:
            self._fail(e)
        finally:
            self._out.close()

    def _write(self) -> None:
        try:
            while not self._out.done() and self.error is None:
                out, ok = self._out.get(0.2)
                if ok:
                    self.sink.emit(out)
                else:
                    self.sink.tick()
                self._cpu["write"] = time.thread_time()
                self.stats.writer_cpu_s = sum(self._cpu.values())
        except Exception as e:
            self._fail(e)

    def close(self, timeout_s: float = 60.0) -> RecordStats:
        """Stop taking samples, write what is queued, finish the file."""
        t0 = time.monotonic()
        self._in.close()
        for t in self._threads:
            t.join(max(0.0, timeout_s - (time.monotonic() - t0)))
        self.stats.drain_s = time.monotonic() - t0
        if self.error is None:
            self.sink.close()
        return self.stats


# --- reading back --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Recorded:
    """One message of a recording: channel topic, message encoding, schema name, times, bytes."""

    topic: str
    encoding: str
    schema: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


def _tuple(schema: Schema | None, channel: Channel, m: Message) -> Recorded:
    return Recorded(channel.topic, channel.message_encoding, schema.name if schema is not None else "",
                    m.log_time, m.publish_time, bytes(m.data))


def read_messages(path: Path, *, log_time_order: bool = True,
                  truncated: list[bool] | None = None) -> Iterator[Recorded]:
    """Every message of an MCAP file (log-time order by default); a file without its summary (a killed
    recorder) is read record by record up to its last complete chunk (``truncated`` gets True)."""
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
        except CUT_SHORT:  # no footer or summary: a file cut short
            summary = None
        if summary is not None:
            for s, c, m in reader.iter_messages(log_time_order=log_time_order):
                yield _tuple(s, c, m)
            return
    if truncated is not None:
        truncated.append(True)
    out = list(_stream(path))
    if log_time_order:
        out.sort(key=lambda r: r.log_time_ns)
    yield from out


def _stream(path: Path) -> Iterator[Recorded]:
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        records = StreamReader(f).records
        while True:
            try:
                r = next(records)
            except StopIteration:
                return
            except CUT_SHORT:  # the record cut by the crash, and everything after it
                return
            if isinstance(r, Schema):
                schemas[r.id] = r
            elif isinstance(r, Channel):
                channels[r.id] = r
            elif isinstance(r, Message) and r.channel_id in channels:
                c = channels[r.channel_id]
                yield _tuple(schemas.get(c.schema_id), c, r)


def is_recording(path: Path) -> bool:
    """Whether an MCAP file is one of ours: it has a msgpack channel with a ``tta/`` schema (from the
    summary; a file without one, from its first records)."""
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except CUT_SHORT:  # not MCAP at all, or cut short
        summary = None
    if summary is not None:
        return any(c.message_encoding == MSGPACK and c.schema_id in summary.schemas
                   and summary.schemas[c.schema_id].name.startswith(SCHEMA_PREFIX)
                   for c in summary.channels.values())
    return any(r.encoding == MSGPACK and r.schema.startswith(SCHEMA_PREFIX) for r in read_first(path, 10_000))


def read_first(path: Path, n: int) -> Iterator[Recorded]:
    """The first ``n`` messages in file order, read record by record (stops at a cut)."""
    for i, r in enumerate(_stream(path)):
        if i >= n:
            return
        yield r


# --- the command ---------------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="tta record", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path, metavar="OUT.mcap", help="the MCAP file to write (replaced)")
    ap.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    ap.add_argument("--keys", nargs="+", metavar="KEYEXPR", help="key expressions (default tta/<robot>/**)")
    ap.add_argument("--robot", help="robot name, the key prefix tta/<robot>/ (default TTA_ROBOT or 'robot')")
    ap.add_argument("--router", help="Zenoh router endpoint to connect to (default TTA_ZENOH__CONNECT)")
    ap.add_argument("--no-foxglove", action="store_true", help="only the raw msgpack channels")
    ap.add_argument("--foxglove-layers", nargs="+", metavar="LAYER",
                    help="map layers of the Foxglove Grid channels, or 'all' (default: "
                         f"{' '.join(DISPLAY_LAYERS)}; the raw channels keep every layer)")
    ap.add_argument("--chunk-mb", type=float, default=4.0, help="chunk size before compression [MiB]")
    ap.add_argument("--zstd-level", type=int, default=ZSTD_LEVEL,
                    help=f"chunk compression level, {ZSTD_FASTEST}..22 (default {ZSTD_LEVEL}; higher: smaller, slower)")
    ap.add_argument("--queue-mb", type=float, default=512.0, help="most payload bytes waiting to be written [MiB]")
    ap.add_argument("--no-fsync", action="store_true", help="flush chunks to the OS but do not fsync them")
    ap.add_argument("--json", action="store_true", help="end with one JSON line of the counts")
    a = ap.parse_args(argv)
    if a.duration is not None and a.duration <= 0:
        ap.error("--duration must be > 0")
    fox_layers: tuple[str, ...] | None = DISPLAY_LAYERS
    if a.foxglove_layers is not None:
        fox_layers = None if a.foxglove_layers == ["all"] else tuple(a.foxglove_layers)
        unknown = [n for n in fox_layers or () if n not in L.ALL]
        if unknown:
            ap.error(f"--foxglove-layers: unknown {', '.join(unknown)} (the layers: {', '.join(L.ALL)})")
    if not ZSTD_FASTEST <= a.zstd_level <= zstandard.MAX_COMPRESSION_LEVEL:
        ap.error(f"--zstd-level must be in [{ZSTD_FASTEST}, {zstandard.MAX_COMPRESSION_LEVEL}]")
    from common.settings import ServiceSettings
    from common.transport import open_session

    settings = ServiceSettings()
    zs = settings.zenoh
    if a.router:
        zs = zs.model_copy(update={"mode": "client", "connect": [a.router], "listen": []})
    robot = a.robot or settings.robot
    exprs = a.keys or [f"{keys.root(robot)}/**"]
    try:
        session = open_session(zs)
    except Exception as e:  # zenoh.ZError: no router at the endpoint
        sys.stderr.write(f"tta record: cannot join Zenoh at {zs.connect} ({e})\n")
        return 1
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    f = open(a.out, "wb")  # noqa: SIM115 - closed below, after the writer threads
    sink = McapSink(f, foxglove=not a.no_foxglove, chunk_size=int(a.chunk_mb * 1024 * 1024), fsync=not a.no_fsync,
                   zstd_level=a.zstd_level, foxglove_layers=fox_layers)
    rec = Recorder(sink, max_queue_bytes=int(a.queue_mb * 1024 * 1024)).start()
    subs = [session.declare_subscriber(e, lambda s: rec.offer(str(s.key_expr), s.payload.to_bytes()))
            for e in exprs]
    sys.stderr.write(f"tta record: recording {', '.join(exprs)} into {a.out}\n")
    sys.stderr.flush()
    t_end = None if a.duration is None else time.monotonic() + a.duration
    while not stop.is_set() and rec.error is None:
        left = None if t_end is None else t_end - time.monotonic()
        if left is not None and left <= 0:
            break
        stop.wait(0.5 if left is None else min(0.5, left))
    for s in subs:
        s.undeclare()
    stats = rec.close()
    f.close()
    session.close()
    sys.stdout.write(stats.summary() + "\n")
    if a.json:
        sys.stdout.write(json.dumps(stats.as_dict()) + "\n")
    if rec.error is not None:
        sys.stderr.write(f"tta record: writing failed: {rec.error}\n")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
