"""``tta replay`` over Zenoh (router in-process on loopback): a ROS 2 bag (rosbag2 sqlite3) and a ROS 1
bag written here with rosbags' writers, holding /tf_static, /odom, the real VLP-16 revolution
(tests/data/real) as PointCloud2, a corrupt PointCloud2 and a topic the bridge does not know.

Played at a high rate, our PointCloud and Odometry arrive in the right count, each equal to what the
bridge's Ingest makes of the same CDR fed in the same order; the corrupt message is counted and skipped,
the unknown topic counted and listed.
"""

from __future__ import annotations

import functools
import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

pytest.importorskip("rosbags", reason="replay needs rosbags (pip install 'tta[ros2]')")

from rosbags.convert.converter import generate_message_converter  # noqa: E402
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

from common import keys  # noqa: E402
from common.kernels.velodyne import decode_packets  # noqa: E402
from common.messages import Message, Odometry, PointCloud, decode, encode  # noqa: E402
from common.ros2.typestore import typestore  # noqa: E402
from common.transport import publisher  # noqa: E402
from services.ros2.ingest import Ingest  # noqa: E402
from services.ros2.settings import Ros2Params  # noqa: E402
from tests.conftest import REPO, wait_for  # noqa: E402
from tools.replay import Stats, play  # noqa: E402

VLP16 = REPO / "tests" / "data" / "real" / "vlp16_75packets.bin"
PC2, ODOM, TF, STR = ("sensor_msgs/msg/PointCloud2", "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage",
                      "std_msgs/msg/String")
T0 = 1_700_000_000_000_000_000
MS = 1_000_000
DEADLINE_S = 20.0
TS = typestore("jazzy")
T = TS.types


def header(stamp_ns: int, frame: str) -> Any:
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9,
                                                                          nanosec=stamp_ns % 10**9), frame_id=frame)


def cdr(msg: Any, ros_type: str) -> bytes:
    return bytes(TS.serialize_cdr(msg, ros_type))


def tf_static() -> bytes:
    q = (0.0, 0.0, math.sin(0.15), math.cos(0.15))  # velodyne yawed 0.3 rad, 0.9 m above base_link
    tr = T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](0.2, 0.0, 0.9),
                                           rotation=T["geometry_msgs/msg/Quaternion"](*q))
    ts = T["geometry_msgs/msg/TransformStamped"](header=header(T0, "base_link"), child_frame_id="velodyne",
                                                 transform=tr)
    return cdr(T[TF](transforms=[ts]), TF)


def odometry(stamp_ns: int, x: float) -> bytes:
    yaw = 0.1 * x
    pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x, -0.5, 0.0),
                                       orientation=T["geometry_msgs/msg/Quaternion"](0.0, 0.0, math.sin(yaw / 2),
                                                                                     math.cos(yaw / 2)))
    zero = T["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
    msg = T[ODOM](header=header(stamp_ns, "odom"), child_frame_id="base_link",
                  pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                  twist=T["geometry_msgs/msg/TwistWithCovariance"](
                      twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)))
    return cdr(msg, ODOM)


def vlp16(stamp_ns: int) -> bytes:
    """The real revolution as the velodyne driver lays it out (22-byte points with ring and time)."""
    r = decode_packets(VLP16.read_bytes())
    rec = np.zeros(len(r.points), np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"),
                                            ("ring", "<u2"), ("time", "<f4")]))
    rec["x"], rec["y"], rec["z"] = r.points.T
    rec["intensity"], rec["ring"], rec["time"] = r.intensity, r.ring, r.time_offset_s
    fields = [T["sensor_msgs/msg/PointField"](name=nm, offset=off, datatype=dt, count=1)
              for nm, off, dt in (("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7), ("ring", 16, 4),
                                  ("time", 18, 7))]
    n = len(rec)
    msg = T[PC2](header=header(stamp_ns, "velodyne"), height=1, width=n, fields=fields, is_bigendian=False,
                 point_step=22, row_step=22 * n, data=rec.view(np.uint8).ravel(), is_dense=True)
    return cdr(msg, PC2)


@functools.cache
def recording() -> list[tuple[str, str, int, bytes]]:
    """(topic, type, receive stamp, CDR) in bag order: each cloud before the odometry that brackets it."""
    return [
        ("/tf_static", TF, T0, tf_static()),
        ("/odom", ODOM, T0 + 1 * MS, odometry(T0 + 1 * MS, 0.0)),
        ("/chatter", STR, T0 + 20 * MS, cdr(T[STR](data="hello"), STR)),
        ("/velodyne_points", PC2, T0 + 60 * MS, vlp16(T0 + 50 * MS)),
        ("/odom", ODOM, T0 + 101 * MS, odometry(T0 + 101 * MS, 1.0)),
        ("/velodyne_points", PC2, T0 + 120 * MS, b"\x00\x01\x00\x00corrupt"),
        ("/velodyne_points", PC2, T0 + 160 * MS, vlp16(T0 + 150 * MS)),
        ("/odom", ODOM, T0 + 201 * MS, odometry(T0 + 201 * MS, 2.0)),
    ]


def topics() -> dict[str, str]:
    return {t: ty for t, ty, _, _ in recording()}


def write_ros2(path: Path, mcap: bool = False) -> Path:
    with Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3) as w:
        conns = {t: w.add_connection(t, ty, typestore=TS) for t, ty in topics().items()}
        for t, _, stamp, raw in recording():
            w.write(conns[t], stamp, raw)
    return path


def write_ros1(path: Path) -> Path:
    ts1 = get_typestore(Stores.ROS1_NOETIC)  # without tf2_msgs: its TFMessage from the .msg text
    ts1.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
    cache: dict[str, object] = {}
    with Writer1(path) as w:
        conns = {t: w.add_connection(t, ty, typestore=ts1) for t, ty in topics().items()}
        for t, ty, stamp, raw in recording():
            if raw.startswith(b"\x00\x01\x00\x00corrupt"):
                data = b"corrupt"
            else:
                data = bytes(generate_message_converter(TS, ts1, ty, ty, cache, src_is2=True, dst_is2=False)(raw))
            w.write(conns[t], stamp, data)
    return path


def expected(p: Ros2Params) -> tuple[list[PointCloud], list[Odometry]]:
    """What the bridge's Ingest makes of the recording, fed in bag order (the waiting cloud after the
    odometry that brackets it)."""
    ing = Ingest(p)
    rec = recording()
    ing.tf_message(rec[0][3], static=True)
    odoms = [ing.odometry(rec[1][3]), ing.odometry(rec[4][3])]
    clouds = [ing.point_cloud(ing.cloud(rec[3][3]), "velodyne", strict=True)]
    odoms.append(ing.odometry(rec[7][3]))
    clouds.append(ing.point_cloud(ing.cloud(rec[6][3]), "velodyne", strict=True))
    return clouds, odoms


def collect(bus: zenoh.Session, key: str) -> tuple[list[bytes], zenoh.Subscriber[None]]:
    got: list[bytes] = []
    return got, bus.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes()))


def check(got_clouds: list[bytes], got_odoms: list[bytes], p: Ros2Params) -> None:
    clouds, odoms = expected(p)
    wait_for(lambda: len(got_clouds) == 2 and len(got_odoms) == 3, DEADLINE_S, what="2 clouds and 3 odometries")
    for raw, want in zip(got_clouds, clouds, strict=True):
        pc = decode(raw, PointCloud)
        assert (pc.stamp_ns, pc.frame_id, pc.sensor, pc.kind) == (want.stamp_ns, "velodyne", "velodyne", "lidar")
        assert len(pc.points) > 20_000
        np.testing.assert_array_equal(pc.points, want.points)
        np.testing.assert_array_equal(pc.intensity, want.intensity)
        np.testing.assert_allclose(pc.T_odom_sensor, want.T_odom_sensor, atol=1e-12)
    # the first cloud halfway between the odometry at 1 ms (x 0) and 101 ms (x 1): base at x 0.49
    np.testing.assert_allclose(decode(got_clouds[0], PointCloud).T_odom_sensor[:3, 3], [0.49 + 0.2 * math.cos(0.049),
                               -0.5 + 0.2 * math.sin(0.049), 0.9], atol=1e-3)
    for raw, want_o in zip(got_odoms, odoms, strict=True):
        o = decode(raw, Odometry)
        assert (o.stamp_ns, o.frame_id) == (want_o.stamp_ns, "odom")
        np.testing.assert_allclose(o.T_odom_base, want_o.T_odom_base, atol=1e-12)


@pytest.mark.parametrize("fmt", ["db3", "mcap", "ros1"])
def test_replay_publishes_what_the_bridge_would_and_skips_the_bad(
        fmt: str, tmp_path: Path, client: Callable[[], zenoh.Session]) -> None:
    bag = write_ros1(tmp_path / "robot.bag") if fmt == "ros1" else write_ros2(tmp_path / "bag2", fmt == "mcap")
    ros = 1 if fmt == "ros1" else 2
    bus, pub_session = client(), client()
    got_clouds, s1 = collect(bus, keys.lidar("robot", "velodyne"))
    got_odoms, s2 = collect(bus, keys.odom("robot"))
    pubs: dict[str, zenoh.Publisher] = {}

    def publish(key: str, msg: Message) -> None:
        pubs.setdefault(key, publisher(pub_session, key, drop=False)).put(encode(msg))

    p = Ros2Params()
    stats = play([bag], p, "robot", publish, rate=20.0)
    check(got_clouds, got_odoms, p)
    assert stats.read == 8 and dict(stats.published) == {"points": 2, "odometry": 3}
    assert dict(stats.skipped) == {"/chatter": 1}
    assert dict(stats.rejected) == ({"cdr": 1} if ros == 2 else {"ros1": 1})
    assert stats.tf_tolerance_used == 0
    s1.undeclare()
    s2.undeclare()


def test_replay_timing_follows_the_bag_divided_by_the_rate(tmp_path: Path) -> None:
    """No Zenoh, a fake clock: each message is sent at its bag offset / rate, a second pass after the first."""
    bag = write_ros2(tmp_path / "bag2")
    now = [0.0]
    sent: list[tuple[float, str]] = []
    stats = play([bag], Ros2Params(), "robot", lambda k, m: sent.append((now[0], k)), rate=2.0, loop=True,
                 passes=2, sleep=lambda s: now.__setitem__(0, now[0] + s), clock=lambda: now[0])
    assert stats.read == 16 and stats.published["odometry"] == 6 and stats.published["points"] == 4
    odom_times = [t for t, k in sent if k.endswith("/odom")]
    span = (201 + 40) / 1000  # first to last stamp plus the median gap of 40 ms, in bag seconds
    want = [(x + k * span) / 2 for k in (0, 1) for x in (0.001, 0.101, 0.201)]
    np.testing.assert_allclose(odom_times, want, atol=1e-9)


def test_tta_replay_command_prints_the_summary(tmp_path: Path, router_endpoint: str) -> None:
    bag = write_ros2(tmp_path / "bag2")
    out = subprocess.run([sys.executable, "-m", "tta.cli", "replay", str(bag / "bag2.db3"), "--fast", "--router",
                          router_endpoint, "--robot", "r1"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    line = out.stdout.strip().splitlines()[-1]
    assert line == ("replay: read 8, published 5 (odometry 3, points 2), skipped 1, rejected 1 (cdr 1); "
                    "skipped topics: /chatter (1)"), line


def test_replay_start_and_duration_keep_the_static_tree(tmp_path: Path) -> None:
    bag = write_ros2(tmp_path / "bag2")
    sent: list[str] = []
    stats = play([bag], Ros2Params(), "robot", lambda k, m: sent.append(k), rate=0.0, start_s=0.05,
                 duration_s=0.1, stats=Stats())
    # the window [50 ms, 150 ms] holds the first cloud, the odometry at 101 ms and the corrupt cloud;
    # /tf_static before it still fills the tree, and the cloud takes the odometry end sample at the end
    assert stats.read == 3 and dict(stats.published) == {"points": 1, "odometry": 1}
    assert dict(stats.rejected) == {"cdr": 1} and stats.tf_tolerance_used == 1


def test_another_type_on_a_configured_topic_is_rejected_as_type(tmp_path: Path) -> None:
    with Writer2(tmp_path / "bag", version=9) as w:
        c = w.add_connection("/odom", STR, typestore=TS)
        w.write(c, T0, cdr(T[STR](data="not odometry"), STR))
    stats = play([tmp_path / "bag"], Ros2Params(), "robot", lambda k, m: None, rate=0.0)
    assert stats.read == 1 and dict(stats.rejected) == {"type": 1} and not stats.published
