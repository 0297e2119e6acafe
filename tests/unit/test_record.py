"""``tta record``'s file (tools/record.py): a few messages written, read back with mcap's own readers.

Channels (one raw msgpack channel per key with our schema name, Foxglove protobuf channels), counts,
log times (stamps, clamped monotonic per channel), publish times; a bad payload recorded raw and
counted; a recorder killed with SIGKILL leaves a file that mcap's stream reader reads up to its last
complete chunk.
"""

from __future__ import annotations

import io
import itertools
import os
import signal
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from mcap.reader import NonSeekingReader, make_reader

from common import keys
from common.messages import GridMap, Health, Odometry, PointCloud, decode_any, encode, to_dict
from tests.conftest import REPO, wait_for
from tools.record import MSGPACK, PROTOBUF, SELF_DESCRIBING, LogTimes, McapSink, Recorder, header_of, read_messages
from tools.replay import play_recording, renamed

S = 1_000_000_000
T0 = 1_700_000_000 * S
R = "robot"


def odom(t: int, x: float) -> Odometry:
    T = np.eye(4)
    T[0, 3] = x
    return Odometry(stamp_ns=t, frame_id="odom", T_odom_base=T)


def cloud(t: int) -> PointCloud:
    pts = np.random.default_rng(t % 97).uniform(-2, 2, (500, 3)).astype(np.float32)
    T = np.eye(4)
    T[2, 3] = 0.8
    return PointCloud(stamp_ns=t, frame_id="lidar", sensor="front", kind="lidar", points=pts, T_odom_sensor=T)


def grid(t: int, seq: int) -> GridMap:
    e = np.full((20, 30), np.nan, np.float32)
    e[3:9, 4:12] = 0.25
    return GridMap(stamp_ns=t, frame_id="odom", resolution=0.1, origin=(-1.0, -1.5), shape=(20, 30),
                   robot_xy=(0.0, 0.0), seq=seq, layers={"elevation": e, "n_points": np.ones((20, 30), np.float32)})


def health(t: int) -> Health:
    return Health(stamp_ns=t, frame_id="", service="mapper", status="ok", sensors={}, counters={"received": 1},
                  config_version=0)


def sample_stream() -> list[tuple[str, bytes, int]]:
    """(key, payload, receive time): 3 odometries (the third stamped before the second), 2 clouds,
    2 maps, 1 health, 1 payload that is no msgpack at all, 1 cloud with a wrong shape."""
    bad = to_dict(cloud(T0 + 5 * S // 10))
    bad["points"]["shape"] = [7, 3]
    out = [
        (keys.odom(R), encode(odom(T0, 0.0))),
        (keys.lidar(R, "front"), encode(cloud(T0 + S // 10))),
        (keys.odom(R), encode(odom(T0 + 2 * S // 10, 0.1))),
        (keys.odom(R), encode(odom(T0 + 1 * S // 10, 0.05))),  # out of order: clamped
        (keys.map_key(R, "fused"), encode(grid(T0 + 2 * S // 10, 1))),
        (keys.health(R, "mapper"), encode(health(T0 + 3 * S // 10))),
        (keys.lidar(R, "front"), b"\xc1 not msgpack"),
        (keys.lidar(R, "front"), msgpack.packb(bad)),
        (keys.lidar(R, "front"), encode(cloud(T0 + 6 * S // 10))),
        (keys.map_key(R, "fused"), encode(grid(T0 + 6 * S // 10, 2))),
    ]
    return [(k, p, T0 + 5 * S + i) for i, (k, p) in enumerate(out)]


def write(path: Path, foxglove: bool = True) -> McapSink:
    with open(path, "wb") as f:
        sink = McapSink(f, foxglove=foxglove, fsync=False)
        for k, p, t in sample_stream():
            sink.write(k, p, t)
        sink.close()
    return sink


def test_log_times_are_stamps_clamped_monotonic_per_topic() -> None:
    lt = LogTimes()
    assert lt.next("a", 100, 5) == (100, False)
    assert lt.next("a", 90, 6) == (100, True)  # older than the last: clamped
    assert lt.next("b", 90, 6) == (90, False)  # another topic keeps its own
    assert lt.next("a", None, 7) == (100, False)  # no stamp: the topic's last
    assert lt.next("c", None, 7) == (7, False)  # no stamp on a new topic: the receive time
    assert lt.next("a", 150, 8) == (150, False)


def test_header_of_reads_schema_and_stamp_without_checking_the_rest() -> None:
    assert header_of(encode(odom(T0, 0.0))) == ("tta/Odometry", T0)
    assert header_of(b"\xc1") == (None, None)
    assert header_of(msgpack.packb([1, 2])) == (None, None)


def test_channels_schemas_counts_and_times(tmp_path: Path) -> None:
    sink = write(tmp_path / "r.mcap")
    with open(tmp_path / "r.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        msgs = list(reader.iter_messages(log_time_order=False))
    by_topic: dict[str, list] = defaultdict(list)
    for schema, channel, m in msgs:
        by_topic[channel.topic].append((schema, channel, m))
    raw = {keys.odom(R), keys.lidar(R, "front"), keys.map_key(R, "fused"), keys.health(R, "mapper")}
    fox = {"/tf", "/tta/sensor/lidar/front", "/tta/map/fused", "/tta/health"}
    assert set(by_topic) == raw | fox
    for t in raw:
        for schema, channel, _ in by_topic[t]:
            assert channel.message_encoding == MSGPACK
            if schema is not None:
                assert schema.encoding == SELF_DESCRIBING and schema.data == b"" and schema.name.startswith("tta/")
    # the payload that is no msgpack map with a schema: on the key's channel without schema
    lidar = by_topic[keys.lidar(R, "front")]
    assert Counter(s.name if s else None for s, _, _ in lidar) == {"tta/PointCloud": 3, None: 1}
    assert [m.data for _, _, m in lidar] == [p for k, p, _ in sample_stream() if k == keys.lidar(R, "front")]
    for t in fox:
        for schema, channel, _ in by_topic[t]:
            assert channel.message_encoding == PROTOBUF and schema is not None and schema.encoding == PROTOBUF
    assert {t: by_topic[t][0][0].name for t in fox} == {
        "/tf": "foxglove.FrameTransforms", "/tta/sensor/lidar/front": "foxglove.PointCloud",
        "/tta/map/fused": "foxglove.Grid", "/tta/health": "foxglove.Log"}
    counts = {t: len(v) for t, v in by_topic.items()}
    assert counts == {keys.odom(R): 3, keys.lidar(R, "front"): 4, keys.map_key(R, "fused"): 2,
                      keys.health(R, "mapper"): 1, "/tf": 3 + 2, "/tta/sensor/lidar/front": 2,
                      "/tta/map/fused": 2, "/tta/health": 1}  # /tf: 3 odometries, 2 lidar extrinsics (base moved)
    # log times: the stamps, the late odometry clamped; publish times: the receive times
    assert [m.log_time for _, _, m in by_topic[keys.odom(R)]] == [T0, T0 + 2 * S // 10, T0 + 2 * S // 10]
    assert [m.log_time for _, _, m in by_topic[keys.map_key(R, "fused")]] == [T0 + 2 * S // 10, T0 + 6 * S // 10]
    recv = {(k, p): t for k, p, t in sample_stream()}
    for _, channel, m in msgs:
        if channel.topic in raw:
            assert m.publish_time == recv[(channel.topic, m.data)]
    for v in by_topic.values():
        times = [m.log_time for _, _, m in v]
        assert times == sorted(times)
    # statistics
    st = summary.statistics
    assert st is not None and st.message_count == len(msgs) == 10 + 10
    assert sink.stats.key(keys.lidar(R, "front")).undecodable == 2
    assert sink.stats.key(keys.odom(R)).reordered == 1
    assert sink.stats.as_dict()["messages"] == 10 and sink.stats.dropped == 0
    for s in summary.chunk_indexes:
        assert s.compression == "zstd"


def test_no_foxglove_writes_only_the_raw_channels(tmp_path: Path) -> None:
    write(tmp_path / "r.mcap", foxglove=False)
    got = list(read_messages(tmp_path / "r.mcap"))
    assert {r.topic for r in got} == {keys.odom(R), keys.lidar(R, "front"), keys.map_key(R, "fused"),
                                      keys.health(R, "mapper")}
    assert len(got) == 10 and all(r.encoding == MSGPACK for r in got)
    assert [r.log_time_ns for r in got] == sorted(r.log_time_ns for r in got)


def grids_of(path: Path) -> list[dict[str, np.ndarray]]:
    from foxglove_schemas_protobuf.Grid_pb2 import Grid

    from common.foxglove.convert import grid_layers

    return [grid_layers(Grid.FromString(r.data)).layers for r in read_messages(path) if r.topic == "/tta/map/fused"]


def test_the_foxglove_grids_carry_the_display_layers_unless_all_are_asked_for(tmp_path: Path) -> None:
    write(tmp_path / "r.mcap")  # the maps have elevation and n_points; only elevation is a display layer
    shown = grids_of(tmp_path / "r.mcap")
    assert len(shown) == 2 and all(set(g) == {"elevation"} for g in shown)
    raw = [decode_any(r.data) for r in read_messages(tmp_path / "r.mcap") if r.topic == keys.map_key(R, "fused")]
    assert all(set(m.layers) == {"elevation", "n_points"} for m in raw)  # the raw channel keeps every layer
    np.testing.assert_array_equal(shown[0]["elevation"], raw[0].layers["elevation"])
    with open(tmp_path / "all.mcap", "wb") as f:
        sink = McapSink(f, foxglove_layers=None, fsync=False)
        for k, p, t in sample_stream():
            sink.write(k, p, t)
        sink.close()
    assert all(set(g) == {"elevation", "n_points"} for g in grids_of(tmp_path / "all.mcap"))


def test_the_zstd_level_is_the_chosen_one_and_both_read_back_the_same(tmp_path: Path) -> None:
    import mcap.writer

    from tools.record import ZSTD_LEVEL

    sizes, contents = {}, {}
    try:
        for level in (-7, 19):
            path = tmp_path / f"l{level}.mcap"
            with open(path, "wb") as f:
                sink = McapSink(f, fsync=False, zstd_level=level)
                assert mcap.writer.zstandard.level == level  # type: ignore[attr-defined]
                for k, p, t in sample_stream() * 20:
                    sink.write(k, p, t)
                sink.close()
            sizes[level], contents[level] = path.stat().st_size, [r.data for r in read_messages(path)]
    finally:
        McapSink(io.BytesIO(), fsync=False, zstd_level=ZSTD_LEVEL)
    assert contents[-7] == contents[19] and len(contents[19]) > 200
    assert sizes[19] < sizes[-7]
    with pytest.raises(ValueError, match="zstd level"):
        McapSink(io.BytesIO(), fsync=False, zstd_level=40)


def test_a_full_queue_drops_and_counts() -> None:
    buf = io.BytesIO()
    sink = McapSink(buf, foxglove=False, fsync=False)
    rec = Recorder(sink, max_queue_bytes=100)  # not started: nothing is taken from the queue
    assert rec.offer("tta/robot/odom", b"x" * 60)
    assert not rec.offer("tta/robot/odom", b"x" * 60)
    assert rec.stats.dropped == 1 and rec.stats.dropped_bytes == 60
    rec.start()
    stats = rec.close()
    assert stats.key("tta/robot/odom").messages == 1 and stats.key("tta/robot/odom").undecodable == 1


class DiskFull(io.BytesIO):
    """A file that takes ``room`` bytes, then fails every write as a full disk does."""

    def __init__(self, room: int) -> None:
        super().__init__()
        self.room = room

    def write(self, b: Any) -> int:
        if self.tell() + len(b) > self.room:
            raise OSError(28, "No space left on device")
        return super().write(b)


def test_a_failed_write_stops_both_threads_and_is_reported() -> None:
    sink = McapSink(DiskFull(64 * 1024), foxglove=True, chunk_size=8 * 1024, fsync=False)
    rec = Recorder(sink).start()
    stream, n = sample_stream(), itertools.count()

    def offer_next() -> bool:
        k, p, _ = stream[next(n) % len(stream)]
        rec.offer(k, p)
        return rec.error is not None

    wait_for(offer_next, 60.0, 0.0, "the write to fail")
    assert isinstance(rec.error, OSError) and rec.error.errno == 28
    dropped = rec.stats.dropped
    assert not rec.offer(*stream[0][:2])  # nothing is taken once the recording has failed
    assert rec.stats.dropped == dropped + 1
    rec.close(timeout_s=30.0)  # returns: the threads have ended, the file is left as it is
    assert not any(t.is_alive() for t in rec._threads)


def test_replay_plays_the_raw_channels_renamed_skipping_foxglove(tmp_path: Path) -> None:
    write(tmp_path / "r.mcap")
    now = [0.0]
    sent: list[tuple[float, str, bytes]] = []
    stats = play_recording(tmp_path / "r.mcap", lambda k, p: sent.append((now[0], k, p)), robot="r2", rate=2.0,
                           sleep=lambda s: now.__setitem__(0, now[0] + s), clock=lambda: now[0])
    assert stats.read == 10 and sum(stats.published.values()) == 10
    assert set(stats.skipped) == {"/tf", "/tta/sensor/lidar/front", "/tta/map/fused", "/tta/health"}
    assert all(k.startswith("tta/r2/") for _, k, _ in sent)
    by_key = defaultdict(list)
    for _, k, p in sent:
        by_key[k].append(p)
    assert by_key["tta/r2/map/fused"] == [p for k, p, _ in sample_stream() if k == keys.map_key(R, "fused")]
    first = next(t for t in sent)  # the pace: log times from the first, divided by the rate
    assert first[0] == 0.0 and decode_any(first[2]).stamp_ns == T0
    assert sent[-1][0] == pytest.approx(0.6 / 2.0)
    assert renamed("tta/robot/odom", None) == "tta/robot/odom"
    with pytest.raises(ValueError):
        renamed("other/odom", "r2")


CHILD = r"""
import sys, time
from tests.unit.test_record import sample_stream
from tools.record import McapSink
f = open(sys.argv[1], "wb")
sink = McapSink(f, foxglove=True, chunk_size=16 * 1024, chunk_max_s=60.0, fsync=True)
stream = sample_stream()
n, chunks, i = 0, 0, 0
while True:
    k, p, t = stream[i % len(stream)]
    sink.write(k, p, t + i)
    n += 1
    i += 1
    if sink.stats.chunks != chunks:
        chunks = sink.stats.chunks
        sys.stdout.write(f"{chunks} {n}\n")
        sys.stdout.flush()
    if chunks >= 6:
        time.sleep(0.01)
"""


def test_a_killed_recorder_leaves_a_file_readable_up_to_its_last_chunk(tmp_path: Path) -> None:
    out = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(out)], cwd=REPO, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    lines: list[str] = []
    try:
        assert proc.stdout is not None
        wait_for(lambda: lines.append(proc.stdout.readline()) or lines[-1].startswith("6 "), 60.0, 0.0,
                 "six chunks on disk")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    chunks, written = map(int, lines[-1].split())
    # mcap's own non-seeking reader: every message of the complete chunks, then the cut
    got = []
    with open(out, "rb") as f:
        try:
            for _, channel, m in NonSeekingReader(f).iter_messages(log_time_order=False):
                got.append((channel.topic, m.data))
        except Exception:  # the record the kill cut short
            pass
    raw = [g for g in got if not g[0].startswith("/")]
    assert len(raw) >= written
    stream = sample_stream()
    assert [d for _, d in raw[:written]] == [stream[i % len(stream)][1] for i in range(written)]
    truncated: list[bool] = []
    again = [r for r in read_messages(out, log_time_order=False, truncated=truncated) if not r.topic.startswith("/")]
    assert truncated == [True] and len(again) == len(raw)
    with open(out, "rb") as f:  # and it has no summary: the seeking reader cannot open it
        with pytest.raises(Exception):  # noqa: B017, PT011 - whatever mcap raises for a missing footer
            make_reader(f).get_summary()
