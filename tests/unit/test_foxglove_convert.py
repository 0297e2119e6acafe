"""common/foxglove/convert.py: our messages as Foxglove protobuf schemas, checked against the schema's
own conventions (pose at the corner of cell (0, 0), rows along +y, packed fields) and read back."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

pytest.importorskip("foxglove_schemas_protobuf", reason="pip install 'tta[foxglove]'")

from foxglove_schemas_protobuf.Grid_pb2 import Grid  # noqa: E402
from foxglove_schemas_protobuf.Log_pb2 import Log  # noqa: E402
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory  # noqa: E402

from common.classes import COLORS_RGB  # noqa: E402
from common.errors import DecodeError  # noqa: E402
from common.foxglove import convert as fx  # noqa: E402
from common.messages import GridMap, Health, PointCloud, SemanticImage  # noqa: E402
from common.ros2.tf import matrix_quaternion, quaternion_matrix  # noqa: E402


def marker_map() -> GridMap:
    """7 x 5 cells at 0.1 m, cell [0, 0] centred at (1.0, -2.0); an asymmetric marker in t_fused."""
    t = np.ones((7, 5), np.float32)
    t[5, 1], t[0, 4], t[2, 3] = 0.0, np.nan, 0.25
    elev = (np.arange(35, dtype=np.float32).reshape(7, 5) * 0.01).astype(np.float32)
    cls = (np.arange(35) % 13).astype(np.uint8).reshape(7, 5)
    return GridMap(stamp_ns=1_700_000_000_123_456_789, frame_id="odom", resolution=0.1, origin=(1.0, -2.0),
                   shape=(7, 5), robot_xy=(1.3, -1.8), seq=3,
                   layers={"t_fused": t, "elevation": elev, "class_id": cls, "age_s": elev.astype(np.float64)})


def test_grid_follows_the_schema_layout_cell_by_cell() -> None:
    m = marker_map()
    g = Grid()
    g.ParseFromString(fx.grid(m).SerializeToString())
    assert (g.frame_id, g.column_count, g.cell_size.x, g.cell_size.y) == ("odom", 7, 0.1, 0.1)
    assert fx.stamp_ns_of(g.timestamp) == m.stamp_ns
    assert math.isclose(g.pose.position.x, 0.95) and math.isclose(g.pose.position.y, -2.05)  # corner of cell 0
    fields = {f.name: f for f in g.fields}
    assert sorted(fields) == ["age_s", "class_id", "elevation", "t_fused"]
    assert fields["class_id"].type == fx.PackedElementField.UINT8
    assert fields["age_s"].type == fx.PackedElementField.FLOAT64
    # Straight from the schema's definition: cell (column c, row r) at r * row_stride + c * cell_stride.
    off = fields["t_fused"].offset

    def t_at(col: int, row: int) -> float:
        at = row * g.row_stride + col * g.cell_stride + off
        return float(np.frombuffer(g.data[at:at + 4], "<f4")[0])

    assert t_at(5, 1) == 0.0 and math.isnan(t_at(0, 4)) and t_at(2, 3) == 0.25 and t_at(1, 3) == 1.0
    assert len(g.data) == 5 * g.row_stride


def test_grid_reads_back_equal() -> None:
    m = marker_map()
    r = fx.grid_layers(fx.grid(m, ["t_fused", "class_id"]))
    assert r.shape == m.shape and r.frame_id == "odom" and r.stamp_ns == m.stamp_ns
    np.testing.assert_allclose(r.origin, m.origin, atol=1e-12)
    np.testing.assert_array_equal(r.layers["t_fused"], m.layers["t_fused"])
    np.testing.assert_array_equal(r.layers["class_id"], m.layers["class_id"])
    assert r.layers["class_id"].dtype == np.uint8
    with pytest.raises(KeyError):
        fx.grid(m, ["nope"])


def test_bad_grids_are_refused_by_kind() -> None:
    g = fx.grid(marker_map())
    short = Grid()
    short.CopyFrom(g)
    short.data = g.data[:-3]
    with pytest.raises(DecodeError) as e:
        fx.grid_layers(short)
    assert e.value.kind == "shape"
    turned = Grid()
    turned.CopyFrom(g)
    turned.pose.orientation.z = 0.5
    with pytest.raises(DecodeError) as e:
        fx.grid_layers(turned)
    assert e.value.kind == "pose"


def test_schema_is_a_self_contained_descriptor_set() -> None:
    name, data = fx.schema(Grid)
    assert name == "foxglove.Grid"
    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:  # dependencies come first, or this fails
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
    back = cls.FromString(fx.grid(marker_map()).SerializeToString())
    assert back.column_count == 7


def test_point_cloud_is_decimated_with_its_intensity() -> None:
    pts = np.arange(300, dtype=np.float32).reshape(100, 3)
    pc = PointCloud(stamp_ns=5, frame_id="velodyne", sensor="front", kind="lidar", points=pts,
                    T_odom_sensor=np.eye(4), intensity=np.arange(100, dtype=np.float32))
    out = fx.point_cloud(pc, max_points=30)
    rec = np.frombuffer(out.data, "<f4").reshape(-1, 4)
    assert out.point_stride == 16 and [f.name for f in out.fields] == ["x", "y", "z", "intensity"]
    assert len(rec) <= 30 and out.frame_id == "velodyne"
    np.testing.assert_array_equal(rec[:, :3], pts[::4][:len(rec)])
    np.testing.assert_array_equal(rec[:, 3], np.arange(100, dtype=np.float32)[::4][:len(rec)])


def test_semantic_image_keeps_the_table_1_colours_exactly() -> None:
    classes = (np.arange(48 * 64) % 13).astype(np.uint8).reshape(48, 64)
    sem = SemanticImage(stamp_ns=7, frame_id="cam", camera="front", classes=classes, K=np.eye(3), dist=np.zeros(5),
                        T_odom_camera=np.eye(4), model="m", tier="sparse", density=0.1, latency_ms=1.0)
    img = fx.semantic_image(sem)
    rgb = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    assert img.format == "png"
    np.testing.assert_array_equal(rgb, np.asarray(COLORS_RGB, np.uint8)[classes])


def test_frame_transform_round_trips_a_rotation() -> None:
    q = np.array([0.1, 0.2, -0.3, 0.9])
    q /= np.linalg.norm(q)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = quaternion_matrix(q), (1.0, 2.0, 3.0)
    ft = fx.frame_transform("odom", "base", T, 9)
    np.testing.assert_allclose([ft.rotation.x, ft.rotation.y, ft.rotation.z, ft.rotation.w], q, atol=1e-12)
    for angle in (math.pi, -math.pi / 2):  # the trace <= 0 branch
        R = np.array([[math.cos(angle), -math.sin(angle), 0], [math.sin(angle), math.cos(angle), 0], [0, 0, 1]])
        np.testing.assert_allclose(quaternion_matrix(matrix_quaternion(R)), R, atol=1e-12)
    base_sensor = fx.relative(T, T @ np.diag([1.0, 1.0, 1.0, 1.0]))
    np.testing.assert_allclose(base_sensor, np.eye(4), atol=1e-12)


def test_health_becomes_a_log_line_with_its_level() -> None:
    h = Health(stamp_ns=3, frame_id="", service="mapper", status="degraded",
               sensors={"lidar/front": {"state": "stale"}, "camera/front": {"state": "ok"}}, counters={},
               config_version=1, detail="no lidar")
    log = fx.health_log(h)
    assert log.level == Log.WARNING and log.name == "tta.mapper"
    assert log.message == "mapper: degraded (no lidar); lidar/front=stale"


# ---------------------------------------------------------------------------------------------- the view


def test_view_maps_keys_to_topics_frames_and_health_changes() -> None:
    from common.foxglove.view import HEALTH_TOPIC, TF_TOPIC, View, schema_class, topic_of
    from common.geometry import translation
    from common.messages import Odometry

    v = View(max_points=10, layers=("t_fused",))
    out = v.add("tta/robot/map/fused", marker_map())
    assert [t for t, _ in out] == ["/tta/map/fused"] and [f.name for f in out[0][1].fields] == ["t_fused"]
    pc = PointCloud(stamp_ns=5, frame_id="velodyne", sensor="front", kind="lidar",
                    points=np.zeros((50, 3), np.float32), T_odom_sensor=translation(1.0, 2.0, 1.5))
    assert [t for t, _ in v.add("tta/robot/sensor/lidar/front", pc)] == ["/tta/sensor/lidar/front"]  # no odom yet
    odo = v.add("tta/robot/odom", Odometry(stamp_ns=4, frame_id="odom", T_odom_base=translation(1.0, 2.0, 0.0)))
    assert odo[0][0] == TF_TOPIC and odo[0][1].transforms[0].child_frame_id == "base"
    first = v.add("tta/robot/sensor/lidar/front", pc)
    assert [t for t, _ in first] == [TF_TOPIC, "/tta/sensor/lidar/front"]
    ext = first[0][1].transforms[0]
    assert (ext.parent_frame_id, ext.child_frame_id) == ("base", "velodyne") and math.isclose(ext.translation.z, 1.5)
    assert [t for t, _ in v.add("tta/robot/sensor/lidar/front", pc)] == ["/tta/sensor/lidar/front"]  # unchanged
    h = Health(stamp_ns=3, frame_id="", service="mapper", status="ok", sensors={}, counters={"a": 1},
               config_version=1)
    assert [t for t, _ in v.add("tta/robot/health/mapper", h)] == [HEALTH_TOPIC]
    assert v.add("tta/robot/health/mapper", h) == []  # only on change
    assert topic_of("tta/robot/semantic/front") == "/tta/semantic/front"
    assert schema_class("/tta/map/elevation").DESCRIPTOR.full_name == "foxglove.Grid"
    with pytest.raises(ValueError):
        topic_of("other/robot/x")


def test_view_converts_only_wanted_topics_and_resends_what_only_changes_rarely() -> None:
    """The bridge's extensions: ``wanted`` skips the conversion of topics nobody listens to (and does not mark
    once-sent things as sent), ``resend_s`` repeats unchanged extrinsics and health lines for late joiners."""
    from common.foxglove.view import HEALTH_TOPIC, TF_TOPIC, View, main_topic
    from common.geometry import translation
    from common.messages import Odometry

    v = View(resend_s=1.0)
    pc = PointCloud(stamp_ns=10, frame_id="velodyne", sensor="front", kind="lidar",
                    points=np.zeros((5, 3), np.float32), T_odom_sensor=translation(1.0, 2.0, 1.5))
    odom = Odometry(stamp_ns=9, frame_id="odom", T_odom_base=translation(1.0, 2.0, 0.0))
    assert v.add("tta/robot/odom", odom, wanted=lambda t: False) == []  # the pose is still taken
    key = "tta/robot/sensor/lidar/front"
    assert [t for t, _ in v.add(key, pc, wanted=lambda t: t == TF_TOPIC)] == [TF_TOPIC]  # the cloud not converted
    assert v.add(key, pc, wanted=lambda t: t == TF_TOPIC) == []  # the extrinsic was sent, unchanged
    later = PointCloud(stamp_ns=10 + 1_000_000_000, frame_id="velodyne", sensor="front", kind="lidar",
                       points=pc.points, T_odom_sensor=pc.T_odom_sensor)
    assert [t for t, _ in v.add(key, later, wanted=lambda t: t == TF_TOPIC)] == [TF_TOPIC]  # again after 1 s
    assert v.add("tta/robot/map/fused", marker_map(), wanted=lambda t: False) == []
    h = Health(stamp_ns=3, frame_id="", service="mapper", status="ok", sensors={}, counters={}, config_version=1)
    assert v.add("tta/robot/health/mapper", h, wanted=lambda t: False) == []  # not marked sent
    assert [t for t, _ in v.add("tta/robot/health/mapper", h)] == [HEALTH_TOPIC]
    assert v.add("tta/robot/health/mapper", h) == []
    h2 = Health(stamp_ns=3 + 1_000_000_000, frame_id="", service="mapper", status="ok", sensors={}, counters={},
                config_version=1)
    assert [t for t, _ in v.add("tta/robot/health/mapper", h2)] == [HEALTH_TOPIC]  # unchanged, but resent
    assert main_topic(key, pc) == "/tta/sensor/lidar/front" and main_topic("tta/robot/odom", odom) == TF_TOPIC
    assert main_topic("tta/robot/health/mapper", h) == HEALTH_TOPIC
