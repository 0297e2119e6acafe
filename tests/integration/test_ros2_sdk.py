"""The ROS 2 bridge against a client nobody here wrote: zenoh-ros2-sdk 0.1.8 (rmw_zenoh keys, its own
attachments, liveliness tokens and CDR), offline: HOME a temp dir and the .msg files generated from
rosbags' types (grid_map's from its .msg texts), so the SDK never tries to clone message repositories.

The SDK publishes /tf_static, /odom and the real VLP-16 revolution (tests/data/real) as PointCloud2;
the bridge converts them with none rejected, the mapper and fuser (in-process) map them, and the fused
map changes inside the scan's footprint only. Late TRANSIENT_LOCAL ROS2Subscribers then fetch the
costmap and grid_map from the bridge's latched publishers, equal to the msgpack fused map cell for cell
(the real scan's map is its own asymmetric test pattern). With Jazzy keys and with Humble's
TypeHashNotSupported; the SDK speaks rmw_zenoh only, so bridge style is covered by test_ros2_bridge.py.

The issue's nested topics (/tta/costmap) meet a bug in the SDK's publisher discovery (see NESTED): they
run once as the SDK ships (a strict xfail, which turns into a failure the day the SDK is fixed) and once
with that one expression corrected, everything else the SDK's own code.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

pytest.importorskip("rosbags", reason="the ROS 2 bridge needs rosbags (pip install 'tta[ros2]')")
sdk = pytest.importorskip("zenoh_ros2_sdk", reason="the outside client: pip install zenoh-ros2-sdk==0.1.8 "
                          "(in the test extra)")

from zenoh_ros2_sdk import message_registry as sdk_registry  # type: ignore[import-untyped]  # noqa: E402
from zenoh_ros2_sdk import session as sdk_session  # noqa: E402
from zenoh_ros2_sdk.qos import QosDurability, QosProfile  # type: ignore[import-untyped]  # noqa: E402

from common import keys  # noqa: E402
from common.gridmap import geometry_of  # noqa: E402
from common.kernels.velodyne import decode_packets  # noqa: E402
from common.messages import GridMap, decode  # noqa: E402
from common.ros2.gridmaps import decode_grid_map, decode_occupancy_grid  # noqa: E402
from common.ros2.typestore import GRIDMAP_INFO_MSG, GRIDMAP_MSG, typestore  # noqa: E402
from services.fuser.service import Fuser  # noqa: E402
from services.fuser.settings import FuserParams, FuserSettings  # noqa: E402
from services.mapper.service import Mapper  # noqa: E402
from services.mapper.settings import MapperSettings  # noqa: E402
from services.ros2.service import Ros2Bridge  # noqa: E402
from services.ros2.settings import Ros2Params, Ros2Settings, Topics  # noqa: E402
from tests.conftest import wait_for, zenoh_settings  # noqa: E402

VLP16 = Path(__file__).resolve().parents[1] / "data" / "real" / "vlp16_75packets.bin"
PC2, ODOM, TF = "sensor_msgs/msg/PointCloud2", "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage"
OCC, GM = "nav_msgs/msg/OccupancyGrid", "grid_map_msgs/msg/GridMap"
TYPES = (PC2, ODOM, TF, OCC, GM)
SEPARATOR = "=" * 80 + "\n"
DEADLINE_S = 20.0
LATE_JOIN_S = 5.0  # the bound for a late TRANSIENT_LOCAL subscriber
#: The output topics: the issue's, and one-token names the SDK's late subscriber can find. zenoh-ros2-sdk
#: 0.1.8's ROS2Subscriber._discover_publishers looks for publishers' liveliness tokens with the topic as
#: ``%tta/costmap`` (its inner '/' not mangled to '%', unlike the tokens it declares itself and rmw_zenoh's
#: ``%tta%costmap``), so it never finds a publisher of a nested topic and never queries its cache.
NESTED = ("/tta/costmap", "/tta/grid_map")
FLAT = ("/tta_costmap", "/tta_grid_map")
SDK_NESTED_BUG = ("zenoh-ros2-sdk 0.1.8 does not mangle the inner '/' of a topic in its publisher discovery, "
                  "so its late TRANSIENT_LOCAL subscriber of /tta/costmap never queries the cache")
#: The robot: base_link at (0.5, -0.3) yawed 0.2 rad in odom, the VLP-16 0.9 m above base_link.
BASE_XY, BASE_YAW, SENSOR_Z = (0.5, -0.3), 0.2, 0.9


def write_msg_files(root: Path) -> None:
    """``<pkg>/msg/<Type>.msg`` for every type the test uses and their dependencies, from rosbags."""
    ts = typestore("jazzy")
    todo, done = list(TYPES), set()
    while todo:
        t = todo.pop()
        if t in done:
            continue
        done.add(t)
        pkg, _, name = t.split("/")
        if pkg == "grid_map_msgs":
            text = GRIDMAP_MSG if name == "GridMap" else GRIDMAP_INFO_MSG
            deps = ["grid_map_msgs/msg/GridMapInfo", "std_msgs/msg/Header", "std_msgs/msg/Float32MultiArray",
                    "geometry_msgs/msg/Pose"] if name == "GridMap" else ["geometry_msgs/msg/Pose"]
        else:
            own, *rest = ts.generate_msgdef(t, ros_version=2)[0].split(SEPARATOR)
            text = own
            deps = [f"{d.split('/')[0]}/msg/{d.split('/')[1]}"
                    for d in (r.splitlines()[0].removeprefix("MSG: ") for r in rest)]
        path = root / pkg / "msg" / f"{name}.msg"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        todo += deps


@pytest.fixture
def offline_sdk(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """HOME in a temp dir, the .msg files written and registered first, and the SDK's process-wide
    session and registry reset before and after (each test has its own router)."""
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.delenv("ZENOH_ROS2_SDK_CACHE", raising=False)
    monkeypatch.delenv("ZENOH_SESSION_CONFIG_URI", raising=False)
    monkeypatch.delenv("ZENOH_CONFIG_OVERRIDE", raising=False)
    monkeypatch.setenv("ROS_DOMAIN_ID", "0")
    root = tmp_path / "msgs"
    write_msg_files(root)
    monkeypatch.setattr(sdk_registry, "_registry", None)
    monkeypatch.setattr(sdk_session.ZenohSession, "_instance", None)
    sdk_registry.get_registry(str(root))
    yield tmp_path
    inst = sdk_session.ZenohSession._instance
    if inst is not None:
        inst.session.close()


def sdk_class(name: str) -> Any:
    cls = sdk.get_message_class(name)
    assert cls is not None, f"the SDK did not load {name}"
    return cls


def header(stamp_ns: int, frame: str) -> Any:
    return sdk_class("std_msgs/msg/Header")(
        stamp=sdk_class("builtin_interfaces/msg/Time")(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=frame)


def vlp16_cloud(stamp_ns: int) -> tuple[dict[str, Any], np.ndarray]:
    """The real revolution as the velodyne driver lays it out (x, y, z, intensity float32, ring uint16,
    time float32: 22-byte points), and its points."""
    r = decode_packets(VLP16.read_bytes())
    n = len(r.points)
    rec = np.zeros(n, np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("ring", "<u2"),
                                ("time", "<f4")]))
    rec["x"], rec["y"], rec["z"] = r.points.T
    rec["intensity"], rec["ring"], rec["time"] = r.intensity, r.ring, r.time_offset_s
    PF = sdk_class("sensor_msgs/msg/PointField")
    fields = [PF(name=nm, offset=off, datatype=dt, count=1)
              for nm, off, dt in (("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7), ("ring", 16, 4),
                                  ("time", 18, 7))]
    msg = dict(header=header(stamp_ns, "velodyne"), height=1, width=n, fields=fields, is_bigendian=False,
               point_step=22, row_step=22 * n, data=rec.view(np.uint8).ravel(), is_dense=True)
    return msg, r.points


def tf_static(stamp_ns: int) -> dict[str, Any]:
    c = sdk_class
    tr = c("geometry_msgs/msg/Transform")(translation=c("geometry_msgs/msg/Vector3")(x=0.0, y=0.0, z=SENSOR_Z),
                                           rotation=c("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0))
    ts = c("geometry_msgs/msg/TransformStamped")(header=header(stamp_ns, "base_link"), child_frame_id="velodyne",
                                                 transform=tr)
    return dict(transforms=[ts])


def odometry(stamp_ns: int) -> dict[str, Any]:
    c = sdk_class
    pose = c("geometry_msgs/msg/Pose")(
        position=c("geometry_msgs/msg/Point")(x=BASE_XY[0], y=BASE_XY[1], z=0.0),
        orientation=c("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(BASE_YAW / 2), w=math.cos(BASE_YAW / 2)))
    zero = c("geometry_msgs/msg/Vector3")(x=0.0, y=0.0, z=0.0)
    return dict(header=header(stamp_ns, "odom"), child_frame_id="base_link",
                pose=c("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=np.zeros(36)),
                twist=c("geometry_msgs/msg/TwistWithCovariance")(
                    twist=c("geometry_msgs/msg/Twist")(linear=zero, angular=zero), covariance=np.zeros(36)))


def discover_with_inner_slashes_mangled(monkeypatch: pytest.MonkeyPatch) -> None:
    """Correct the SDK's publisher discovery for nested topics: it builds its liveliness pattern from
    ``self.topic`` with only the leading '/' dropped; hand it the topic with the inner ones written as
    '%' (rmw_zenoh's mangling, which the SDK applies to the tokens it declares) for that one call."""
    discover = sdk.ROS2Subscriber._discover_publishers

    def mangled(self: Any) -> list[str]:
        topic = self.topic
        self.topic = "/" + topic.lstrip("/").replace("/", "%")
        try:
            return list(discover(self))
        finally:
            self.topic = topic

    monkeypatch.setattr(sdk.ROS2Subscriber, "_discover_publishers", mangled)


def matching(p: Any) -> bool:
    """Whether the SDK publisher's zenoh publisher has a subscriber (the stub says bool; it is a status)."""
    return bool(p.pub.matching_status.matching)


def odom_points(points: np.ndarray) -> np.ndarray:
    c, s = math.cos(BASE_YAW), math.sin(BASE_YAW)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return np.asarray((points.astype(np.float64) + [0, 0, SENSOR_Z]) @ R.T + [BASE_XY[0], BASE_XY[1], 0.0])


@pytest.mark.slow
@pytest.mark.parametrize("distro", ["jazzy", "humble"])
@pytest.mark.parametrize(("out_topics", "sdk_fixed"), [
    pytest.param(FLAT, False, id="flat"),
    pytest.param(NESTED, True, id="nested-discovery-fixed"),
    pytest.param(NESTED, False, id="nested-as-shipped", marks=(
        pytest.mark.xfail(strict=True, raises=AssertionError, reason=SDK_NESTED_BUG)))])
def test_sdk_robot_in_fused_map_out_to_late_sdk_subscribers(
        distro: str, out_topics: tuple[str, str], sdk_fixed: bool, offline_sdk: Path,
        client: Callable[[], zenoh.Session], router_endpoint: str, monkeypatch: pytest.MonkeyPatch) -> None:
    costmap, grid_map = out_topics
    if sdk_fixed:
        discover_with_inner_slashes_mangled(monkeypatch)
    port = int(router_endpoint.rsplit(":", 1)[1])
    type_hash = "TypeHashNotSupported" if distro == "humble" else None
    z = zenoh_settings(router_endpoint)
    mapper = Mapper(client(), MapperSettings(zenoh=z, health_period_s=0.2))
    fuser = Fuser(client(), FuserSettings(zenoh=z, health_period_s=0.2, http={"port": 0},
                                          fuser=FuserParams(state_path=offline_sdk / "tunables.json")))
    bridge = Ros2Bridge(client(), Ros2Settings(zenoh=z, health_period_s=0.2, stale_after_s=30.0, ros2=Ros2Params(
        distro=distro, topics=Topics(cameras=[], costmap=costmap, grid_map=grid_map))))
    services = (mapper, fuser, bridge)
    for svc in services:
        svc.start()
    bus = client()
    fused: list[bytes] = []
    fused_sub = bus.declare_subscriber(keys.map_key("robot", "fused"), lambda s: fused.append(s.payload.to_bytes()))
    try:
        pubs = {t: sdk.ROS2Publisher(t, ty, router_ip="127.0.0.1", router_port=port, type_hash=type_hash)
                for t, ty in (("/tf_static", TF), ("/odom", ODOM), ("/velodyne_points", PC2))}
        for t, p in pubs.items():  # the SDK's publishers have no cache: the bridge must listen first
            wait_for(partial(matching, p), DEADLINE_S, what=f"the bridge subscribed to {t}")
        t0 = time.time_ns()
        pubs["/tf_static"].publish(**tf_static(t0))
        pubs["/odom"].publish(**odometry(t0))
        wait_for(lambda: bridge.counters.get("published.odometry") == 1, DEADLINE_S, what="odometry through")
        cloud, points = vlp16_cloud(t0)
        pubs["/velodyne_points"].publish(**cloud)
        wait_for(lambda: bridge.counters.get("published.points") == 1, DEADLINE_S, what="the scan through")
        c = bridge.counters.snapshot()
        assert (c["received.tf_static"], c["received.odom"], c["received.lidar"], c.get("rejected", 0)) == (1, 1, 1, 0)

        m = decode(wait_for(lambda: [f for f in fused if decode(f, GridMap).layers["n_points"].any()], DEADLINE_S,
                            what="a fused map with the scan")[-1], GridMap)
        geom = geometry_of(m)
        ix, iy = (np.asarray(i) for i in geom.index_of(odom_points(points)[:, :2]))
        inside = (ix >= 0) & (iy >= 0) & (ix < m.shape[0]) & (iy < m.shape[1])
        footprint = np.zeros(m.shape, bool)
        footprint[ix[inside], iy[inside]] = True
        mapped = np.isfinite(m.layers["elevation"])
        assert inside.sum() > 1000 and mapped.sum() > 0.5 * footprint.sum(), (inside.sum(), mapped.sum())
        assert not (mapped & ~footprint).any()  # the map changed inside the scan's footprint only
        wait_for(lambda: bridge.counters.get("published.grid_map") >= 1, DEADLINE_S, what="maps out")
        stamp = decode(fused[-1], GridMap).stamp_ns

        got: dict[str, Any] = {}
        t_late = time.monotonic()
        subs = [sdk.ROS2Subscriber(t, ty, callback=lambda msg, t=t: got.setdefault(t, msg), router_ip="127.0.0.1",
                                   router_port=port, type_hash=type_hash,
                                   qos=QosProfile(durability=QosDurability.TRANSIENT_LOCAL, history_depth=1))
                for t, ty in ((costmap, OCC), (grid_map, GM))]
        wait_for(lambda: len(got) == 2, LATE_JOIN_S - (time.monotonic() - t_late),
                 what="both maps for the late subscribers")
        latest = next(decode(f, GridMap) for f in reversed(fused) if decode(f, GridMap).stamp_ns == stamp)
        store = sdk_session.ZenohSession.get_instance().store
        occ = decode_occupancy_grid(bytes(store.serialize_cdr(got[costmap], OCC)), distro)  # type: ignore[arg-type]
        gm = decode_grid_map(bytes(store.serialize_cdr(got[grid_map], GM)), distro)  # type: ignore[arg-type]
        tf = latest.layers["t_fused"].astype(np.float64)
        np.testing.assert_array_equal(occ.values, np.where(np.isnan(tf), -1, np.clip(np.rint(100 * (1 - tf)), 0, 100)))
        assert set(gm.layers) == set(latest.layers) and gm.shape == latest.shape
        for name, layer in latest.layers.items():
            np.testing.assert_array_equal(gm.layers[name], layer.astype(np.float32), err_msg=name)
        np.testing.assert_allclose(gm.origin_xy, latest.origin, atol=1e-9)
        np.testing.assert_allclose(occ.cell0_center_xy, latest.origin, atol=1e-9)
        assert occ.stamp_ns == gm.stamp_ns == latest.stamp_ns and occ.frame_id == gm.frame_id == "odom"
        for s in subs:
            s.close()
        for p in pubs.values():
            p.close()
    finally:
        fused_sub.undeclare()
        for svc in services:
            svc.stop()
