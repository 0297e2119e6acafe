"""The ROS 2 bridge over Zenoh (router in-process on loopback) against a robot played by this test: CDR
made with rosbags' own serialize_cdr, on rmw_zenoh keys with attachments (Jazzy hashes, Humble's
TypeHashNotSupported) or zenoh-bridge-ros2dds keys under a namespace.

In: /tf_static (latched before the bridge starts), /odom and PointCloud2 -> our PointCloud whose
points land where the TF chain at the cloud's stamp puts them; bad payloads rejected by reason while
the next good one goes through. Out: our fused GridMap -> OccupancyGrid and GridMap that a late
subscriber fetches from the latched publishers and that equal the input cell for cell.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np
import pytest
import zenoh
import zenoh.ext as zx

pytest.importorskip("rosbags", reason="the ROS 2 bridge needs rosbags (pip install 'tta[ros2]')")

from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402
from rosbags.typesys.store import Typestore  # noqa: E402

from common import keys  # noqa: E402
from common.messages import GridMap, Health, Image, Odometry, PointCloud, decode, encode  # noqa: E402
from common.ros2 import keys as rk  # noqa: E402
from common.ros2.gridmaps import decode_grid_map, decode_occupancy_grid  # noqa: E402
from common.ros2.typestore import GRIDMAP_INFO_MSG, GRIDMAP_MSG  # noqa: E402
from common.transport import MSGPACK, get_bytes  # noqa: E402
from services.ros2.service import Ros2Bridge  # noqa: E402
from services.ros2.settings import CameraTopics, Ros2Params, Ros2Settings, Topics  # noqa: E402
from tests.conftest import wait_for, zenoh_settings  # noqa: E402

PC2, ODOM, TF, IMG, INFO = ("sensor_msgs/msg/PointCloud2", "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage",
                            "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo")
STORES = {"humble": Stores.ROS2_HUMBLE, "jazzy": Stores.ROS2_JAZZY}
#: (style, distro, namespace) of the three ways a robot is met.
CASES = {"jazzy": ("rmw_zenoh", "jazzy", None), "humble": ("rmw_zenoh", "humble", None),
         "bridge_ns": ("bridge", "jazzy", "/robot1")}
DEADLINE_S = 15.0


def _store(distro: str) -> Typestore:
    ts = get_typestore(STORES[distro])
    ts.register({**get_types_from_msg(GRIDMAP_INFO_MSG, "grid_map_msgs/msg/GridMapInfo"),
                 **get_types_from_msg(GRIDMAP_MSG, "grid_map_msgs/msg/GridMap")})
    return ts


TYPESTORES = {d: _store(d) for d in STORES}


# --- the robot side: rosbags CDR on ROS keys --------------------------------------------------------


def rodrigues(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    """Rotation matrix about ``axis`` by ``angle`` [rad] (independent of the quaternion code under test)."""
    n = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    K = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    return np.asarray(np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K, np.float64)


def quat(axis: tuple[float, float, float], angle: float) -> tuple[float, float, float, float]:
    n = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    s = math.sin(angle / 2)
    return (float(n[0] * s), float(n[1] * s), float(n[2] * s), math.cos(angle / 2))


def pose_matrix(t: tuple[float, float, float], axis: tuple[float, float, float], angle: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rodrigues(axis, angle)
    T[:3, 3] = t
    return T


@dataclass
class Robot:
    """A ROS 2 robot's publications, as rmw_zenoh or zenoh-bridge-ros2dds would put them on Zenoh."""

    session: zenoh.Session
    p: Ros2Params
    seq: int = 0
    gid: bytes = bytes(range(16))
    latched: list[Any] = field(default_factory=list)
    pubs: dict[str, zenoh.Publisher] = field(default_factory=dict)

    @property
    def ts(self) -> Typestore:
        return TYPESTORES[self.p.distro]

    def key(self, topic: str, ros_type: str, distro: str | None = None) -> str:
        if self.p.style == "bridge":
            return rk.bridge_key(topic, self.p.namespace)
        full = topic if self.p.namespace is None else self.p.namespace + topic
        return rk.data_key(full, ros_type, distro or self.p.distro, self.p.domain_id)  # type: ignore[arg-type]

    def attachment(self) -> bytes | None:
        self.seq += 1
        return rk.encode_attachment(self.seq, time.time_ns(), self.gid) if self.p.style == "rmw_zenoh" else None

    def cdr(self, msg: Any, ros_type: str) -> bytes:
        return bytes(self.ts.serialize_cdr(msg, ros_type))

    def publisher(self, topic: str, ros_type: str, distro: str | None = None) -> zenoh.Publisher:
        key = self.key(topic, ros_type, distro)
        if key not in self.pubs:
            self.pubs[key] = self.session.declare_publisher(key)
        return self.pubs[key]

    def matched(self, *topics: tuple[str, str]) -> None:
        """Wait until the bridge's subscriptions reach this robot's publishers of ``topics``."""
        for topic, ros_type in topics:
            wait_for(partial(matching, self.publisher(topic, ros_type)), DEADLINE_S, what=f"a subscriber of {topic}")

    def put(self, topic: str, ros_type: str, payload: bytes, *, attach: bool = True, distro: str | None = None) -> None:
        self.publisher(topic, ros_type, distro).put(payload, attachment=self.attachment() if attach else None)

    def latch(self, topic: str, ros_type: str, payload: bytes) -> None:
        """Publish once with a cache of one sample, as a TRANSIENT_LOCAL publisher does."""
        pub = zx.declare_advanced_publisher(  # miss detection: sequence numbers, so no session timestamping needed
            self.session, self.key(topic, ros_type), cache=zx.CacheConfig(1), publisher_detection=True,
            sample_miss_detection=zx.MissDetectionConfig(heartbeat=0.5, sporadic_heartbeat=None))
        pub.put(payload, attachment=self.attachment(), timestamp=self.session.new_timestamp())
        self.latched.append(pub)

    # messages
    def header(self, stamp_ns: int, frame: str) -> Any:
        T = self.ts.types
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9,
                                                                              nanosec=stamp_ns % 10**9),
                                        frame_id=frame)

    def tf(self, stamp_ns: int, parent: str, child: str, T: np.ndarray,
           q: tuple[float, float, float, float]) -> bytes:
        t = self.ts.types
        tr = t["geometry_msgs/msg/Transform"](translation=t["geometry_msgs/msg/Vector3"](*T[:3, 3]),
                                               rotation=t["geometry_msgs/msg/Quaternion"](*q))
        ts = t["geometry_msgs/msg/TransformStamped"](header=self.header(stamp_ns, parent), child_frame_id=child,
                                                     transform=tr)
        return self.cdr(t[TF](transforms=[ts]), TF)

    def odom(self, stamp_ns: int, xyz: tuple[float, float, float], q: tuple[float, float, float, float],
             frame: str = "odom") -> bytes:
        t = self.ts.types
        pose = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](*xyz),
                                           orientation=t["geometry_msgs/msg/Quaternion"](*q))
        zero = t["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
        msg = t[ODOM](header=self.header(stamp_ns, frame), child_frame_id="base_link",
                      pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                      twist=t["geometry_msgs/msg/TwistWithCovariance"](
                          twist=t["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)))
        return self.cdr(msg, ODOM)

    def cloud(self, stamp_ns: int, pts: np.ndarray, frame: str = "velodyne", x_datatype: int = 7) -> bytes:
        """x, y, z float32 and intensity at a 16-byte point step (``x_datatype`` 2 = uint8: unsupported)."""
        t = self.ts.types
        n = len(pts)
        rec = np.zeros((n, 4), np.float32)
        rec[:, :3], rec[:, 3] = pts, np.arange(n, dtype=np.float32)
        fields = [t["sensor_msgs/msg/PointField"](name=c, offset=4 * i, datatype=x_datatype if c == "x" else 7,
                                                  count=1) for i, c in enumerate(("x", "y", "z", "intensity"))]
        msg = t[PC2](header=self.header(stamp_ns, frame), height=1, width=n, fields=fields, is_bigendian=False,
                     point_step=16, row_step=16 * n, data=rec.view(np.uint8).ravel(), is_dense=True)
        return self.cdr(msg, PC2)

    def image(self, stamp_ns: int, rgb: np.ndarray, frame: str) -> bytes:
        h, w, _ = rgb.shape
        msg = self.ts.types[IMG](header=self.header(stamp_ns, frame), height=h, width=w, encoding="rgb8",
                                 is_bigendian=0, step=3 * w, data=rgb.ravel())
        return self.cdr(msg, IMG)

    def camera_info(self, stamp_ns: int, K: np.ndarray, h: int, w: int, frame: str) -> bytes:
        t = self.ts.types
        roi = t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        P = np.c_[K, np.zeros(3)].ravel()
        msg = t[INFO](header=self.header(stamp_ns, frame), height=h, width=w, distortion_model="plumb_bob",
                      d=np.zeros(5), k=K.ravel(), r=np.eye(3).ravel(), p=P, binning_x=0, binning_y=0, roi=roi)
        return self.cdr(msg, INFO)


# --- fixtures ---------------------------------------------------------------------------------------


@pytest.fixture(params=sorted(CASES))
def params(request: pytest.FixtureRequest) -> Ros2Params:
    style, distro, ns = CASES[request.param]
    cams = [CameraTopics(name="front", image="/camera/image_raw", camera_info="/camera/camera_info")]
    return Ros2Params(style=style, distro=distro, namespace=ns, tf_wait_s=2.0, topics=Topics(cameras=cams))


@dataclass
class Rig:
    robot: Robot
    start: Callable[[], Ros2Bridge]
    bus: zenoh.Session


@pytest.fixture
def rig(client: Callable[[], zenoh.Session], router_endpoint: str, params: Ros2Params) -> Iterator[Rig]:
    started: list[Ros2Bridge] = []

    def start() -> Ros2Bridge:
        b = Ros2Bridge(client(), Ros2Settings(zenoh=zenoh_settings(router_endpoint), health_period_s=0.2,
                                              stale_after_s=30.0, ros2=params))
        b.start()
        started.append(b)
        return b

    yield Rig(Robot(client(), params), start, client())
    for b in started:
        b.stop()


def collect(bus: zenoh.Session, key: str) -> tuple[list[zenoh.Sample], zenoh.Subscriber[None]]:
    got: list[zenoh.Sample] = []
    return got, bus.declare_subscriber(key, got.append)


def matching(pub: zenoh.Publisher) -> bool:
    return bool(pub.matching_status.matching)  # type: ignore[attr-defined]  # the stub says bool, it is a status


def keep_first(got: dict[str, zenoh.Sample], name: str, sample: zenoh.Sample) -> None:
    got.setdefault(name, sample)


def health(bus: zenoh.Session) -> Health:
    replies = get_bytes(bus, keys.health("robot", "ros2"), timeout_s=2.0)
    assert replies, "no health reply from the bridge"
    return decode(replies[0][1], Health)


def counter(bus: zenoh.Session, name: str) -> int:
    return health(bus).counters.get(name, 0)


T_BASE_VELODYNE = pose_matrix((0.3, -0.1, 1.2), (0.2, 0.3, 1.0), 0.7)
Q_BASE_VELODYNE = quat((0.2, 0.3, 1.0), 0.7)
YAW = 0.5


# --- in ---------------------------------------------------------------------------------------------


def test_cloud_lands_where_tf_static_and_odom_at_its_stamp_put_it(rig: Rig) -> None:
    r = rig.robot
    t0 = time.time_ns()
    r.latch("/tf_static", TF, r.tf(t0, "base_link", "velodyne", T_BASE_VELODYNE, Q_BASE_VELODYNE))  # before the bridge
    bridge = rig.start()
    clouds, s1 = collect(rig.bus, keys.lidar("robot", "velodyne"))
    odoms, s2 = collect(rig.bus, keys.odom("robot"))
    wait_for(lambda: bridge.counters.get("tf_transforms") == 1, DEADLINE_S, what="/tf_static from the cache")
    r.matched(("/odom", ODOM), ("/velodyne_points", PC2))
    q = quat((0, 0, 1), YAW)
    r.put("/odom", ODOM, r.odom(t0, (1.0, 2.0, 0.0), q))
    wait_for(lambda: odoms, DEADLINE_S, what="our Odometry")
    pts = np.random.default_rng(0).uniform(-5, 5, (500, 3)).astype(np.float32)
    r.put("/velodyne_points", PC2, r.cloud(t0 + 50_000_000, pts))  # ahead of the odometry: it waits for TF
    wait_for(lambda: bridge.waiting, DEADLINE_S, what="the cloud waiting for TF at its stamp")
    r.put("/odom", ODOM, r.odom(t0 + 100_000_000, (2.0, 2.0, 0.0), q))
    wait_for(lambda: clouds, DEADLINE_S, what="our PointCloud")
    pc = decode(clouds[0].payload.to_bytes(), PointCloud)
    T_expected = pose_matrix((1.5, 2.0, 0.0), (0, 0, 1), YAW) @ T_BASE_VELODYNE
    np.testing.assert_allclose(pc.T_odom_sensor, T_expected, atol=1e-9)
    np.testing.assert_array_equal(pc.points, pts)  # in their own frame, with that frame's pose
    in_odom = pts.astype(np.float64) @ T_expected[:3, :3].T + T_expected[:3, 3]
    np.testing.assert_allclose(pc.points @ pc.T_odom_sensor[:3, :3].T + pc.T_odom_sensor[:3, 3], in_odom, atol=2e-5)
    assert (pc.stamp_ns, pc.frame_id, pc.sensor, pc.kind) == (t0 + 50_000_000, "velodyne", "velodyne", "lidar")
    np.testing.assert_array_equal(pc.intensity, np.arange(500, dtype=np.float32))
    wait_for(lambda: len(odoms) == 2, DEADLINE_S, what="the second Odometry")
    o = decode(odoms[1].payload.to_bytes(), Odometry)
    np.testing.assert_allclose(o.T_odom_base, pose_matrix((2.0, 2.0, 0.0), (0, 0, 1), YAW), atol=1e-12)
    assert o.frame_id == "odom"
    h = wait_for(lambda: [x for x in [health(rig.bus)] if x.counters.get("published.points")], 5.0,
                 what="health")[0]
    assert h.counters.get("rejected", 0) == 0 and h.counters["received.lidar"] == 1, h.counters
    assert h.sensors["lidar/velodyne"]["state"] == "ok" and h.info and h.info["style"] == rig.robot.p.style
    s1.undeclare()
    s2.undeclare()


def test_bad_payloads_are_rejected_by_reason_and_the_next_good_one_goes_through(rig: Rig) -> None:
    r = rig.robot
    bridge = rig.start()
    clouds, sub = collect(rig.bus, keys.lidar("robot", "velodyne"))
    r.matched(("/velodyne_points", PC2))
    t0 = time.time_ns()
    r.put("/velodyne_points", PC2, b"\x00\x01\x00\x00garbage")
    wait_for(lambda: bridge.counters.get("rejected.cdr") == 1, DEADLINE_S, what="garbage rejected as cdr")
    r.put("/velodyne_points", PC2, r.cloud(t0, np.ones((4, 3), np.float32), x_datatype=2))
    wait_for(lambda: bridge.counters.get("rejected.dtype") == 1, DEADLINE_S, what="uint8 x rejected as dtype")
    r.put("/velodyne_points", PC2, r.cloud(t0, np.ones((4, 3), np.float32), frame="nowhere"))
    wait_for(lambda: bridge.counters.get("rejected.unknown_frame") == 1, DEADLINE_S,
             what="a frame TF never names rejected after tf_wait_s")
    if r.p.style == "rmw_zenoh":
        r.put("/velodyne_points", PC2, r.cloud(t0, np.ones((4, 3), np.float32), frame="odom"), attach=False)
        wait_for(lambda: bridge.counters.get("rejected.attachment") == 1, DEADLINE_S, what="no attachment rejected")
    assert not clouds
    other = "humble" if r.p.distro == "jazzy" else "jazzy"  # the hash chunk is a wildcard: any distro feeds it
    wait_for(partial(matching, r.publisher("/velodyne_points", PC2, other)), DEADLINE_S,
             what="the subscriber for the other distro's key")
    pts = np.array([[1.0, 2.0, 3.0]], np.float32)
    r.put("/velodyne_points", PC2, r.cloud(t0, pts, frame="odom"), distro=other)
    wait_for(lambda: clouds, DEADLINE_S, what="the good cloud after the bad ones")
    pc = decode(clouds[0].payload.to_bytes(), PointCloud)
    np.testing.assert_array_equal(pc.points, pts)
    np.testing.assert_array_equal(pc.T_odom_sensor, np.eye(4))
    assert pc.frame_id == "odom"
    h = health(rig.bus)
    rejected = {k: v for k, v in h.counters.items() if k.startswith("rejected.")}
    expected = {"rejected.cdr": 1, "rejected.dtype": 1, "rejected.unknown_frame": 1}
    if r.p.style == "rmw_zenoh":
        expected["rejected.attachment"] = 1
    assert rejected == expected and h.counters["rejected"] == sum(expected.values())
    assert h.counters["published.points"] == 1
    sub.undeclare()


def test_image_with_camera_info_gets_its_optical_frame_pose(rig: Rig) -> None:
    r = rig.robot
    bridge = rig.start()
    images, sub = collect(rig.bus, keys.camera_image("robot", "front"))
    r.matched(("/tf_static", TF), ("/odom", ODOM), ("/camera/image_raw", IMG), ("/camera/camera_info", INFO))
    t0 = time.time_ns()
    T_base_cam = pose_matrix((0.4, 0.0, 0.8), (1.0, -1.0, 1.0), 2.0 * math.pi / 3)  # a REP-103 optical frame
    r.put("/tf_static", TF, r.tf(t0, "base_link", "camera_optical", T_base_cam, quat((1.0, -1.0, 1.0),
                                                                                       2.0 * math.pi / 3)))
    r.put("/odom", ODOM, r.odom(t0, (3.0, -1.0, 0.0), quat((0, 0, 1), YAW)))
    rgb = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3)
    K = np.array([[50.0, 0, 3.0], [0, 50.0, 2.0], [0, 0, 1]])
    r.put("/camera/image_raw", IMG, r.image(t0, rgb, "camera_optical"))
    wait_for(lambda: bridge.counters.get("rejected.no_camera_info") == 1, DEADLINE_S, what="image before its info")
    r.put("/camera/camera_info", INFO, r.camera_info(t0, K, 4, 6, "camera_optical"))
    wait_for(lambda: bridge.counters.get("received.camera_info") == 1, DEADLINE_S, what="the CameraInfo taken")
    r.put("/camera/image_raw", IMG, r.image(t0, rgb, "camera_optical"))
    wait_for(lambda: images, DEADLINE_S, what="our Image")
    img = decode(images[0].payload.to_bytes(), Image)
    np.testing.assert_array_equal(img.rgb, rgb)
    np.testing.assert_array_equal(img.K, K)
    np.testing.assert_allclose(img.T_odom_camera, pose_matrix((3.0, -1.0, 0.0), (0, 0, 1), YAW) @ T_base_cam,
                               atol=1e-9)
    assert (img.camera, img.frame_id, img.depth) == ("front", "camera_optical", None)
    sub.undeclare()


# --- out --------------------------------------------------------------------------------------------


def fused_map() -> GridMap:
    """7 x 5 cells, free everywhere but an asymmetric marker: occupied at [5, 1], unknown at [0, 4],
    75 % occupied at [2, 3]; an elevation ramp and a uint8 class layer."""
    t = np.ones((7, 5), np.float32)
    t[5, 1], t[0, 4], t[2, 3] = 0.0, np.nan, 0.25
    elev = (np.arange(35, dtype=np.float32).reshape(7, 5) * 0.01).astype(np.float32)
    cls = (np.arange(35) % 13).astype(np.uint8).reshape(7, 5)
    return GridMap(stamp_ns=1_700_000_000_123_456_789, frame_id="odom", resolution=0.1, origin=(1.0, -2.0),
                   shape=(7, 5), robot_xy=(1.3, -1.8), seq=3, layers={"t_fused": t, "elevation": elev,
                                                                     "class_id": cls})


def test_fused_map_reaches_a_late_subscriber_as_costmap_and_grid_map_cell_for_cell(rig: Rig) -> None:
    p = rig.robot.p
    bridge = rig.start()
    fused = rig.bus.declare_publisher(keys.map_key("robot", "fused"), encoding=MSGPACK)
    wait_for(partial(matching, fused), DEADLINE_S, what="the bridge's map subscription")
    m = fused_map()
    fused.put(encode(m))
    wait_for(lambda: bridge.counters.get("published.grid_map") == 1, DEADLINE_S, what="maps published")
    ts = rig.robot.ts
    got: dict[str, zenoh.Sample] = {}
    late = rig.bus  # its subscribers are declared after the maps were published
    subs = []
    for topic, ros_type in (("/tta/costmap", "nav_msgs/msg/OccupancyGrid"),
                            ("/tta/grid_map", "grid_map_msgs/msg/GridMap")):
        key = rig.robot.key(topic, ros_type)
        subs.append(zx.declare_advanced_subscriber(late, key, partial(keep_first, got, topic),
                                                   history=zx.HistoryConfig(detect_late_publishers=True)))
    wait_for(lambda: len(got) == 2, DEADLINE_S, what="both latched maps for the late subscriber")
    occ_raw, gm_raw = (got[k].payload.to_bytes() for k in ("/tta/costmap", "/tta/grid_map"))
    # Straight from rosbags: OccupancyGrid data[x + y * width], x fastest.
    occ: Any = ts.deserialize_cdr(occ_raw, "nav_msgs/msg/OccupancyGrid")
    assert (occ.info.width, occ.info.height, occ.header.frame_id) == (7, 5, "odom")
    assert (occ.data[5 + 1 * 7], occ.data[0 + 4 * 7], occ.data[2 + 3 * 7]) == (100, -1, 75)
    assert int((occ.data == 0).sum()) == 32
    np.testing.assert_allclose(np.array([occ.info.origin.position.x, occ.info.origin.position.y]), [0.95, -2.05])
    # ... and through the pure layer's decoders: every cell, every layer.
    o = decode_occupancy_grid(occ_raw, p.distro)
    t = m.layers["t_fused"].astype(np.float64)
    expected = np.where(np.isnan(t), -1, np.clip(np.rint(100 * (1 - t)), 0, 100)).astype(np.int8)
    np.testing.assert_array_equal(o.values, expected)
    g = decode_grid_map(gm_raw, p.distro)
    assert set(g.layers) == set(m.layers) and g.shape == (7, 5) and g.frame_id == "odom"
    for name, layer in m.layers.items():
        np.testing.assert_array_equal(g.layers[name], layer.astype(np.float32))  # NaN where NaN
    np.testing.assert_allclose(g.origin_xy, m.origin)
    gm: Any = ts.deserialize_cdr(gm_raw, "grid_map_msgs/msg/GridMap")
    raw_t = np.asarray(gm.data[0].data)
    assert raw_t[3 * 7 + 1] == 0.0 and np.isnan(raw_t[0 * 7 + 6])  # grid_map (0, 0) is the +x/+y corner
    for name in ("/tta/costmap", "/tta/grid_map"):
        att = got[name].attachment
        if p.style == "rmw_zenoh":
            assert att is not None and rk.decode_attachment(att.to_bytes()).seq == 1
        else:
            assert att is None
    tokens = [str(x.ok.key_expr) for x in late.liveliness().get("@ros2_lv/**", timeout=2.0) if x.ok]
    if p.style == "rmw_zenoh":
        hash_chunk = rig.robot.key("/tta/costmap", "nav_msgs/msg/OccupancyGrid").rsplit("/", 1)[1]
        assert any(f"/MP/%/%/tta_bridge/%tta%costmap/nav_msgs::msg::dds_::OccupancyGrid_/{hash_chunk}/:1:,1:,:,:,,"
                   in tk for tk in tokens), tokens
        assert any("/MP/%/%/tta_bridge/%tta%grid_map/grid_map_msgs::msg::dds_::GridMap_/" in tk for tk in tokens)
        assert any("/MS/%/%/tta_bridge/%velodyne_points/" in tk for tk in tokens)
        assert any(tk.endswith("/NN/%/%/tta_bridge") for tk in tokens)
    else:
        assert tokens == []
    for s in subs:
        s.undeclare()
