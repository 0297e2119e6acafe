"""``tta record`` and ``tta replay FILE.mcap`` against live Zenoh (loopback, multicast off).

- The running system (``dev up`` with the simulator) recorded for 20 s by ``tta record`` in a
  subprocess, read back with the ``mcap`` package's own reader: every key present, counts within 5 % of
  an independent subscriber's over the same stamps, every msgpack payload decodes, every protobuf
  message decodes with a class built from its channel's FileDescriptorSet, log times monotonic per
  channel in file order, and the fused maps the REST API served equal, cell for cell, both the
  recorded msgpack map and the Foxglove Grid of the same stamp.
- Replay reproduces the mapper exactly: a mapper fed message by message is recorded; the recording's
  odometry and clouds replayed (renamed to another robot) into a fresh mapper, message by message, give
  the same maps. Why exact: the mapper's map is a deterministic function of the sequence of odometry and
  range messages it integrates (MapBuilder reads no clock except for ``age_s`` and the time-variance
  growth, which is 0 by default); the live mapper's inboxes are latest-wins and it takes all odometry
  before the range data of a step, so a free-running mapper's sequence depends on thread timing. Fed
  one message at a time (the next sent once the mapper counted the last), both mappers integrate the
  same sequence, so every layer but ``age_s`` (wall-clock seconds since a cell's update) is bitwise equal.
- ``tta record`` killed with SIGKILL leaves a file readable up to its last chunk; ``tta replay`` on a
  recording; ``tta bench record --quick``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from collections import Counter, defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import zenoh
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import NonSeekingReader, make_reader

from common import keys
from common import layers as L
from common.foxglove.convert import grid_layers
from common.foxglove.view import DISPLAY_LAYERS
from common.messages import GridMap, Odometry, PointCloud, decode, decode_any, encode
from common.settings import ZenohSettings
from common.transport import open_session, publisher
from services.mapper.service import Mapper
from services.mapper.settings import MapperSettings
from tests.conftest import REPO, wait_for, zenoh_settings
from tools.record import MSGPACK, PROTOBUF, McapSink, Recorder, header_of, read_messages
from tools.replay import play_recording

pytestmark = pytest.mark.slow

RECORD_S = 20.0


def proto_class(schema: Any) -> Any:
    """A message class from a channel's schema (FileDescriptorSet), built without our generated code."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def assert_layers_equal(a: dict[str, np.ndarray], b: dict[str, np.ndarray], skip: tuple[str, ...] = ()) -> None:
    assert set(a) == set(b)
    for name in a:
        if name not in skip:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)  # NaN equals NaN


# --- the running system, 20 s -----------------------------------------------------------------------


def test_record_the_running_system(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from tests.integration.test_system import all_ok, start, stop

    # A 6 m map (120 x 120 cells) instead of 10 m: at the default size the system publishes ~100 MB/s and
    # the recorder needs ~0.65 of a core (no drops on an idle 2-core machine, `tta bench record`); a test
    # must hold on a loaded one, where this one checks the file, not the recorder's speed.
    monkeypatch.setenv("TTA_MAPPER__ELEVATION__LENGTH_M", "[6.0, 6.0]")
    sysrun = start(tmp_path)
    try:
        wait_for(lambda: all_ok(sysrun.api), 120.0, 0.5, "segmenter, mapper and fuser ok")
        seen: list[tuple[str, int | None]] = []
        lock = threading.Lock()

        def count(s: zenoh.Sample) -> None:
            k, stamp = str(s.key_expr), header_of(s.payload.to_bytes())[1]
            with lock:
                seen.append((k, stamp))

        served: dict[tuple[int, int], GridMap] = {}
        polling = threading.Event()

        def poll() -> None:
            with httpx.Client(timeout=5.0) as http:
                while not polling.is_set():
                    try:
                        r = http.get(sysrun.api + "/maps/fused", params={"format": "msgpack"})
                        if r.status_code == 200:
                            m = decode(r.content, GridMap)
                            if len(served) < 40:
                                served.setdefault((m.stamp_ns, m.seq), m)
                    except httpx.HTTPError:
                        pass
                    polling.wait(0.5)

        with open_session(ZenohSettings(mode="client", connect=[sysrun.router])) as bus:
            sub = bus.declare_subscriber(f"{keys.root('robot')}/**", count)
            poller = threading.Thread(target=poll, daemon=True)
            poller.start()
            out = tmp_path / "system.mcap"
            rec = subprocess.run([sys.executable, "-m", "tta.cli", "record", str(out), "--duration", str(RECORD_S),
                                  "--router", sysrun.router, "--json"], cwd=REPO, capture_output=True, text=True,
                                 timeout=300)
            polling.set()
            poller.join(10)
            sub.undeclare()
    finally:
        if sysrun.proc.poll() is None:
            stop(sysrun)
    assert rec.returncode == 0, rec.stderr[-3000:]
    report = json.loads(rec.stdout.strip().splitlines()[-1])
    assert report["foxglove_errors"] == {} and report["undecodable"] == 0, report

    # --- read back with mcap's reader, in file order
    per_channel_times: dict[int, list[int]] = defaultdict(list)
    file_stamps: dict[str, list[int]] = defaultdict(list)
    classes: dict[int, Any] = {}
    fused_raw: list[tuple[int, int, bytes]] = []  # (stamp, seq, payload) on map/fused, in order
    fused_grid: list[bytes] = []
    fused_key = keys.map_key("robot", "fused")
    clamped = 0
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert all(c.compression == "zstd" for c in summary.chunk_indexes)
        for schema, channel, m in reader.iter_messages(log_time_order=False):
            per_channel_times[channel.id].append(m.log_time)
            if channel.message_encoding == MSGPACK:
                msg = decode_any(m.data)  # every recorded payload is one of our messages
                assert schema is not None and schema.name == "tta/" + msg.SCHEMA and schema.encoding == ""
                file_stamps[channel.topic].append(msg.stamp_ns)
                clamped += m.log_time != msg.stamp_ns
                assert m.log_time >= msg.stamp_ns
                if channel.topic == fused_key:
                    assert isinstance(msg, GridMap)
                    fused_raw.append((msg.stamp_ns, msg.seq, m.data))
            else:
                assert channel.message_encoding == PROTOBUF and schema is not None and schema.encoding == PROTOBUF
                if channel.id not in classes:
                    classes[channel.id] = proto_class(schema)
                pm = classes[channel.id].FromString(m.data)
                assert pm.ByteSize() == len(m.data)
                if channel.topic == "/tta/map/fused":
                    fused_grid.append(m.data)
    assert clamped == sum(v["reordered"] for v in report["keys"].values())
    for ch, times in per_channel_times.items():
        assert times == sorted(times), f"channel {ch}: log times not monotonic"

    # --- every key, counts within 5 % of the independent subscriber over the same stamps
    lo = min(min(v) for v in file_stamps.values())
    hi = max(max(v) for v in file_stamps.values())
    indep: Counter[str] = Counter()
    ranges = {k: (min(v), max(v)) for k, v in file_stamps.items()}
    keys_in_window = set()
    for k, stamp in seen:
        if stamp is None:
            continue
        if lo + 10**9 <= stamp <= hi - 10**9:  # a second inside the window: the recorder was subscribed
            keys_in_window.add(k)
        if k in ranges and ranges[k][0] <= stamp <= ranges[k][1]:
            indep[k] += 1
    assert keys_in_window <= set(file_stamps), sorted(keys_in_window - set(file_stamps))
    expected = {keys.odom("robot"), keys.lidar("robot", "front"), keys.map_key("robot", "elevation"), fused_key,
                keys.camera_image("robot", "front"), keys.semantic("robot", "front"),
                *(keys.health("robot", s) for s in keys.SERVICES)}
    assert expected <= set(file_stamps), sorted(expected - set(file_stamps))
    for k, v in file_stamps.items():
        assert abs(len(v) - indep[k]) <= max(1, 0.05 * indep[k]), (k, len(v), indep[k], report["dropped"])
    assert len(file_stamps[keys.lidar("robot", "front")]) >= RECORD_S  # 10 Hz nominal, 2-4 Hz on a loaded machine

    # --- the fused maps the REST API served: equal to the recorded map and to its Foxglove Grid
    assert len(fused_grid) == len(fused_raw)
    index = {(s, q): i for i, (s, q, _) in enumerate(fused_raw)}
    matched = 0
    for (stamp, seq), m in served.items():
        i = index.get((stamp, seq))
        if i is None:
            continue
        matched += 1
        rec_map = decode(fused_raw[i][2], GridMap)
        assert (rec_map.origin, rec_map.shape, rec_map.resolution) == (m.origin, m.shape, m.resolution)
        assert_layers_equal(rec_map.layers, m.layers, skip=(L.AGE_S,))
        # the REST API re-ages a map served over a second after it arrived, in whole seconds
        d = (m.layers[L.AGE_S] - rec_map.layers[L.AGE_S])[np.isfinite(m.layers[L.AGE_S])]
        assert np.allclose(d, np.round(d), atol=1e-3) and (d >= 0).all()
        g = grid_layers(proto_class_of_grid().FromString(fused_grid[i]))
        assert g.stamp_ns == stamp and g.shape == m.shape and g.origin == pytest.approx(m.origin, abs=1e-9)
        shown = [n for n in DISPLAY_LAYERS if n in rec_map.layers]  # the Grid's default layers
        assert_layers_equal(g.layers, {n: rec_map.layers[n] for n in shown})
    assert matched >= 5, (matched, len(served), len(fused_raw))


def proto_class_of_grid() -> Any:
    from foxglove_schemas_protobuf.Grid_pb2 import Grid

    return Grid


# --- replay reproduces the mapper ---------------------------------------------------------------------


def terrain_cloud(x0: float, stamp_ns: int, seed: int) -> PointCloud:
    """A sloped, bumpy patch around the robot at ``x0``, seen from a sensor 0.8 m above it."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-3.0, 3.0, (20_000, 2)) + [x0, 0.0]
    z = 0.1 * xy[:, 0] + 0.05 * np.sin(3 * xy[:, 1]) + rng.normal(0, 0.01, len(xy))
    T = np.eye(4)
    T[:3, 3] = (x0, 0.0, 0.8)
    pts = np.c_[xy - [x0, 0.0], z - 0.8].astype(np.float32)  # in the sensor frame (no rotation)
    return PointCloud(stamp_ns=stamp_ns, frame_id="lidar", sensor="front", kind="lidar", points=pts, T_odom_sensor=T)


def odometry(x: float, stamp_ns: int) -> Odometry:
    T = np.eye(4)
    T[0, 3] = x
    return Odometry(stamp_ns=stamp_ns, frame_id="odom", T_odom_base=T, cov=np.eye(6) * 1e-4)


def paced(m: Mapper, put: Callable[[str, bytes], None]) -> Callable[[str, bytes], None]:
    """Send one message and wait until the mapper has taken it (its received counter)."""
    def send(key: str, payload: bytes) -> None:
        n = m.counters.get("received")
        put(key, payload)
        wait_for(lambda: m.counters.get("received") > n, 30.0, 0.005, f"the mapper to take {key}")
    return send


def test_replay_into_a_fresh_mapper_reproduces_the_recorded_maps(
        tmp_path: Path, client: Callable[[], zenoh.Session], router_endpoint: str) -> None:
    live = Mapper(client(), MapperSettings(zenoh=zenoh_settings(router_endpoint), robot="robot", health_period_s=0.2))
    fresh = Mapper(client(), MapperSettings(zenoh=zenoh_settings(router_endpoint), robot="r2", health_period_s=0.2))
    live.start()
    fresh.start()
    try:
        out = tmp_path / "mapper.mcap"
        f = open(out, "wb")  # noqa: SIM115
        rec = Recorder(McapSink(f, foxglove=True, fsync=False)).start()
        rec_session = client()
        sub = rec_session.declare_subscriber(f"{keys.root('robot')}/**",
                                             lambda s: rec.offer(str(s.key_expr), s.payload.to_bytes()))
        # the recorder's subscription has reached the router once it records the mapper's health
        wait_for(lambda: rec.stats.key(keys.health("robot", "mapper")).messages > 0, 30.0, what="the recorder live")
        src = client()
        pubs: dict[str, zenoh.Publisher] = {}

        def put(key: str, payload: bytes) -> None:
            pubs.setdefault(key, publisher(src, key, drop=False)).put(payload)

        send = paced(live, put)
        t0 = 1_700_000_000_000_000_000
        n_scans = 12
        for i in range(n_scans):
            x = 0.35 * i  # past the recentring threshold now and then
            send(keys.odom("robot"), encode(odometry(x, t0 + i * 100_000_000)))
            send(keys.lidar("robot", "front"), encode(terrain_cloud(x, t0 + i * 100_000_000 + 1_000_000, i)))
        wait_for(lambda: live.counters.get("published") == n_scans, 30.0, what="a map per scan")
        elev = keys.map_key("robot", "elevation")
        wait_for(lambda: rec.stats.key(elev).messages == n_scans, 30.0, what="the maps recorded")
        sub.undeclare()
        rec.close()
        f.close()

        recorded = [decode(r.data, GridMap) for r in read_messages(out) if r.topic == elev]
        assert [m.seq for m in recorded] == list(range(1, n_scans + 1))
        got: list[bytes] = []
        r2_health: list[bytes] = []

        def on_r2(s: zenoh.Sample) -> None:
            (got if str(s.key_expr) == keys.map_key("r2", "elevation") else r2_health).append(s.payload.to_bytes())
        out_sub = client().declare_subscriber(f"{keys.root('r2')}/**", on_r2)
        wait_for(lambda: r2_health, 30.0, what="the map subscriber live")
        stats = play_recording(out, paced(fresh, put), robot="r2", rate=0.0,
                               select=lambda k: k.endswith("/odom") or "/sensor/" in k)
        assert dict(stats.published) == {"Odometry": n_scans, "PointCloud": n_scans}
        wait_for(lambda: len(got) == n_scans, 30.0, what="the fresh mapper's maps")
        out_sub.undeclare()
        replayed = {m.seq: m for m in (decode(p, GridMap) for p in got)}
        assert fresh.counters.get("recentred") == live.counters.get("recentred") > 0
        for want in recorded:
            m = replayed[want.seq]
            assert (m.stamp_ns, m.origin, m.shape, m.robot_xy) == (want.stamp_ns, want.origin, want.shape,
                                                                   want.robot_xy)
            assert_layers_equal(m.layers, want.layers, skip=(L.AGE_S,))
            assert np.isfinite(m.layers[L.ELEVATION]).sum() > 1000
    finally:
        live.stop()
        fresh.stop()


# --- the command: killed, replayed; the bench -------------------------------------------------------


def test_tta_record_killed_with_sigkill_reads_back_to_its_last_chunk_and_replays(
        tmp_path: Path, client: Callable[[], zenoh.Session], router_endpoint: str) -> None:
    out = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "tta.cli", "record", str(out), "--router", router_endpoint,
                             "--chunk-mb", "0.25"], cwd=REPO, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert proc.stderr is not None
        assert "recording" in proc.stderr.readline()
        s = client()
        key = keys.lidar("robot", "front")
        pub = publisher(s, key, drop=False)
        i = 0

        def pump() -> bool:
            nonlocal i
            for _ in range(5):
                pub.put(encode(terrain_cloud(0.0, 1_700_000_000_000_000_000 + i * 100_000_000, i % 3)))
                i += 1
            return out.stat().st_size > 3 * 256 * 1024
        wait_for(pump, 60.0, 0.05, "a few chunks on disk")
        sent = i
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    with open(out, "rb") as f:
        got = []
        try:
            for _, channel, m in NonSeekingReader(f).iter_messages(log_time_order=False):
                got.append((channel.topic, m.log_time))
        except Exception:  # the record the kill cut short
            pass
    raw = [t for c, t in got if c == key]
    assert 0 < len(raw) <= sent
    # consecutive clouds from the first one the recorder heard (its subscription may miss the very first)
    assert raw == [raw[0] + j * 100_000_000 for j in range(len(raw))]
    # and tta replay plays it, to its last complete chunk
    seen: list[bytes] = []
    listen = client().declare_subscriber(keys.lidar("r9", "front"), lambda smp: seen.append(smp.payload.to_bytes()))
    r = subprocess.run([sys.executable, "-m", "tta.cli", "replay", str(out), "--fast", "--router", router_endpoint,
                        "--robot", "r9"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip().splitlines()[-1].startswith(f"replay: read {len(raw)}, published {len(raw)} ")
    wait_for(lambda: len(seen) == len(raw), 30.0, what="the replayed clouds")
    listen.undeclare()
    assert [decode(p, PointCloud).stamp_ns for p in seen] == raw


def test_bench_record_quick_prints_per_key_figures() -> None:
    out = subprocess.run([sys.executable, "-m", "tta.cli", "bench", "record", "--quick"], cwd=REPO,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    fig = json.loads(out.stdout.strip().splitlines()[-1])
    assert fig["bench"] == "record"
    for k in ("odom", "lidar_front", "camera_front_image"):
        assert fig[f"{k}_msgs_per_s"] > 0 and fig[f"{k}_bytes_per_s"] > 0, k
    assert fig["recorder_cpu_share"] > 0 and fig["recorder_dropped"] >= 0
    assert any(line.startswith("odom_msgs_per_s ") for line in out.stdout.splitlines())


def test_replay_tells_our_recordings_from_rosbag2_mcap(tmp_path: Path) -> None:
    pytest.importorskip("rosbags", reason="the rosbag2 side needs rosbags (pip install 'tta[ros2]')")
    from tests.integration.test_replay import write_ros2
    from tools.replay import _is_recording

    bag = write_ros2(tmp_path / "bag2", mcap=True)
    ros_file = next(bag.glob("*.mcap"))
    ours = tmp_path / "ours.mcap"
    with open(ours, "wb") as f:
        sink = McapSink(f, fsync=False)
        sink.write(keys.odom("robot"), encode(odometry(0.0, 1)), 2)
        sink.close()
    assert _is_recording(ours) and not _is_recording(ros_file)
    (bag / "metadata.yaml").rename(tmp_path / "metadata.yaml")  # a bare rosbag2 .mcap: still not ours
    assert not _is_recording(ros_file)
