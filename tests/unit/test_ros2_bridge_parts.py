"""The ROS 2 bridge without Zenoh: settings from the environment, the keys and liveliness tokens they
give, the conversion state (odometry frames, the rotation -> quaternion used for the TF edge), and the
``tta up --ros2`` child."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from pydantic import ValidationError

pytest.importorskip("rosbags", reason="the ROS 2 bridge needs rosbags (pip install 'tta[ros2]')")

from rosbags.typesys import Stores, get_typestore  # noqa: E402

from common.errors import DecodeError, InvalidInput, TransformError  # noqa: E402
from common.ros2.keys import GRID_MAP_HASH, HASH_NOT_SUPPORTED  # noqa: E402
from common.ros2.tf import TransformStamped, matrix_quaternion, quaternion_matrix  # noqa: E402
from services.ros2.endpoints import inputs, liveliness_tokens, outputs  # noqa: E402
from services.ros2.ingest import Ingest  # noqa: E402
from services.ros2.settings import Ros2Params, Ros2Settings, Topics  # noqa: E402
from tta.cli import build_children, parser  # noqa: E402

TS = get_typestore(Stores.ROS2_JAZZY)
ZID = "1f2e3d"


def test_settings_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TTA_ROS2__STYLE", "bridge")
    monkeypatch.setenv("TTA_ROS2__DISTRO", "humble")
    monkeypatch.setenv("TTA_ROS2__NAMESPACE", "/robot1/")
    monkeypatch.setenv("TTA_ROS2__TOPICS__LIDARS", json.dumps([{"topic": "ouster/points", "sensor": "os1"}]))
    p = Ros2Settings().ros2
    assert (p.style, p.distro, p.namespace, p.topics.lidars[0].topic) == ("bridge", "humble", "/robot1",
                                                                          "/ouster/points")
    assert Ros2Settings().http.port == 8083


@pytest.mark.parametrize("bad", [{"style": "dds"}, {"distro": "iron"}, {"namespace": "/a b"},
                                 {"topics": {"odom": "/odom/"}}, {"grid_map_type_hash": "RIHS01_xyz"},
                                 {"topics": {"lidars": [{"sensor": "a"}, {"sensor": "a", "topic": "/b"}]}},
                                 {"topics": {"tf": "/odom"}}])
def test_bad_settings_are_refused(bad: dict[str, object]) -> None:
    with pytest.raises(ValidationError):
        Ros2Params.model_validate(bad)


def test_rmw_zenoh_inputs_take_any_hash_and_outputs_carry_the_distro_hash() -> None:
    p = Ros2Params(distro="humble", namespace="/robot1", topics=Topics(cameras=[]))
    keys = {e.role: e.key for e in inputs(p)}
    assert keys["lidar"] == "0/robot1/velodyne_points/sensor_msgs::msg::dds_::PointCloud2_/*"
    assert keys["tf_static"] == "0/robot1/tf_static/tf2_msgs::msg::dds_::TFMessage_/*"
    out = {e.role: e.key for e in outputs(p)}
    assert out["costmap"] == f"0/robot1/tta/costmap/nav_msgs::msg::dds_::OccupancyGrid_/{HASH_NOT_SUPPORTED}"
    jazzy = {e.role: e.key for e in outputs(Ros2Params(domain_id=7))}
    assert jazzy["grid_map"] == f"7/tta/grid_map/grid_map_msgs::msg::dds_::GridMap_/{GRID_MAP_HASH}"
    other = "RIHS01_" + "a" * 64
    assert outputs(Ros2Params(grid_map_type_hash=other))[1].key.endswith(other)


def test_bridge_style_keys_are_plain_topics_under_the_namespace_and_declare_no_tokens() -> None:
    p = Ros2Params(style="bridge", namespace="/botX")
    assert [e.key for e in inputs(p)] == ["botX/tf_static", "botX/tf", "botX/odom", "botX/velodyne_points",
                                          "botX/camera/camera_info", "botX/camera/image_raw"]
    assert [e.key for e in outputs(p)] == ["botX/tta/costmap", "botX/tta/grid_map"]
    assert liveliness_tokens(p, ZID) == []


def test_liveliness_tokens_name_the_node_every_input_and_both_maps() -> None:
    tokens = liveliness_tokens(Ros2Params(namespace="/robot1", topics=Topics(cameras=[])), ZID)
    assert tokens[0] == f"@ros2_lv/0/{ZID}/0/0/NN/%/%robot1/tta_bridge"
    kinds = [t.split("/")[5] for t in tokens[1:]]
    assert kinds == ["MS"] * 4 + ["MP"] * 2
    assert [t.split("/")[4] for t in tokens[1:]] == [str(i) for i in range(1, 7)]  # distinct entity ids
    assert tokens[-2].endswith("/%robot1%tta%costmap/nav_msgs::msg::dds_::OccupancyGrid_/"
                               + TS.hash_rihs01("nav_msgs/msg/OccupancyGrid") + "/:1:,1:,:,:,,")
    assert "/%robot1%velodyne_points/sensor_msgs::msg::dds_::PointCloud2_/" in tokens[4]
    assert tokens[4].endswith("/2::,5:,:,:,,")  # best effort, depth 5


def odom_cdr(frame: str, child: str, xyz: tuple[float, float, float], yaw: float, stamp_ns: int = 10**18) -> bytes:
    t = TS.types
    q = t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    pose = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](*xyz), orientation=q)
    zero = t["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
    hdr = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=0),
                                   frame_id=frame)
    msg = t["nav_msgs/msg/Odometry"](
        header=hdr, child_frame_id=child, pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose,
                                                                                           covariance=np.zeros(36)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=t["geometry_msgs/msg/Twist"](linear=zero,
                                                                                            angular=zero),
                                                          covariance=np.zeros(36)))
    return bytes(TS.serialize_cdr(msg, "nav_msgs/msg/Odometry"))


def test_odometry_of_another_child_frame_is_composed_to_the_base_and_feeds_tf() -> None:
    ing = Ingest(Ros2Params())
    ing.tf.add([TransformStamped("base_footprint", "base_link", 0, np.array([0.0, 0.0, 0.2]),
                                 np.array([0.0, 0.0, 0.0, 1.0]))], static=True)
    o = ing.odometry(odom_cdr("odom", "base_footprint", (1.0, 2.0, 0.0), math.pi / 2))
    np.testing.assert_allclose(o.T_odom_base[:3, 3], [1.0, 2.0, 0.2], atol=1e-12)
    np.testing.assert_allclose(o.T_odom_base[:2, 0], [0.0, 1.0], atol=1e-12)  # x forward now points to +y
    assert (o.frame_id, o.twist) == ("odom", None)  # the twist was in base_footprint: dropped
    np.testing.assert_allclose(ing.pose("base_link", 10**18), o.T_odom_base, atol=1e-12)
    assert ing.our_frame("odom") == "odom" and ing.our_frame("base_link") == "base"


def test_odometry_in_another_frame_is_refused_and_strict_lookups_do_not_use_the_tolerance() -> None:
    ing = Ingest(Ros2Params(tf_tolerance_s=0.1))
    with pytest.raises(InvalidInput) as e:
        ing.odometry(odom_cdr("map", "base_link", (0.0, 0.0, 0.0), 0.0))
    assert e.value.kind == "frame"
    ing.odometry(odom_cdr("odom", "base_link", (1.0, 0.0, 0.0), 0.0))
    assert ing.pose("base_link", 10**18 + 50_000_000)[0, 3] == 1.0  # within the tolerance: the end sample
    with pytest.raises(TransformError):
        ing.pose("base_link", 10**18 + 50_000_000, strict=True)
    assert ing.tf.tolerance_ns == 100_000_000  # a strict lookup leaves the buffer as it was


@pytest.mark.parametrize("seed", range(4))
def test_rotation_to_quaternion_round_trips_also_near_half_turns(seed: int) -> None:
    rng = np.random.default_rng(seed)
    qs = [rng.normal(size=4) for _ in range(50)] + [np.array(v, float) for v in
                                                     ([1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1])]
    for q in qs:
        R = quaternion_matrix(q / np.linalg.norm(q))
        np.testing.assert_allclose(quaternion_matrix(matrix_quaternion(R)), R, atol=1e-12)


def test_tta_up_ros2_starts_the_bridge_on_its_own_port() -> None:
    a = parser().parse_args(["up", "--api", "127.0.0.1:9000", "--state-dir", "/tmp/x", "--ros2"])
    c = {ch.name: ch for ch in build_children(a, "tok")}
    assert c["ros2"].argv[1:] == ["-m", "services.ros2"] and c["ros2"].live_url == "http://127.0.0.1:9003/livez"
    assert c["ros2"].env["TTA_HTTP__PORT"] == "9003" and "TTA_API_TOKEN" not in c["ros2"].env
    a = parser().parse_args(["up", "--state-dir", "/tmp/x"])
    assert "ros2" not in {ch.name for ch in build_children(a, "tok")}


def image_cdr(encoding: str, data: np.ndarray, stamp_ns: int, frame: str = "cam_optical") -> bytes:
    t = TS.types
    h, w = data.shape[:2]
    hdr = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9,
                                                                          nanosec=stamp_ns % 10**9), frame_id=frame)
    msg = t["sensor_msgs/msg/Image"](header=hdr, height=h, width=w, encoding=encoding, is_bigendian=0,
                                     step=data.nbytes // h, data=np.ascontiguousarray(data).view(np.uint8).ravel())
    return bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/Image"))


def info_cdr(h: int, w: int) -> bytes:
    t = TS.types
    hdr = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="cam_optical")
    roi = t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    K = np.array([40.0, 0, 2, 0, 40.0, 1.5, 0, 0, 1])
    msg = t["sensor_msgs/msg/CameraInfo"](header=hdr, height=h, width=w, distortion_model="plumb_bob", d=np.zeros(5),
                                          k=K, r=np.eye(3).ravel(), p=np.zeros(12), binning_x=0, binning_y=0, roi=roi)
    return bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/CameraInfo"))


def test_a_depth_image_pairs_with_the_colour_image_of_its_frame_size_and_time() -> None:
    ing = Ingest(Ros2Params(odom_frame="cam_optical", depth_sync_s=0.05))  # the camera is the odom frame here
    rgb = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    mm = np.full((4, 5), 1500, np.uint16)
    mm[0, 0] = 0  # no measurement
    t0 = 2 * 10**9
    with pytest.raises(InvalidInput) as e:
        ing.color(image_cdr("rgb8", rgb, t0), "front")
    assert e.value.kind == "no_camera_info"
    ing.camera_info(info_cdr(4, 5), "front")
    ing.depth(image_cdr("16UC1", mm, t0 + 20_000_000), "front")
    img, paired = ing.image(ing.color(image_cdr("rgb8", rgb, t0), "front"), "front")
    assert paired and img.depth is not None and img.frame_id == "odom"
    assert np.isnan(img.depth[0, 0]) and img.depth[1, 1] == pytest.approx(1.5)
    np.testing.assert_array_equal(img.rgb, rgb)
    _, paired = ing.image(ing.color(image_cdr("rgb8", rgb, t0 + 100_000_000), "front"), "front")
    assert not paired  # 80 ms from the depth image: published without depth
    with pytest.raises(DecodeError):
        ing.depth(image_cdr("rgb8", rgb, t0), "front")  # colour on the depth topic
