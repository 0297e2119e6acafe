"""common/ros2/tf.py: chain lookups with interpolation against hand-computed poses, history and errors."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from common.errors import TransformError
from common.ros2 import convert
from common.ros2.tf import TfBuffer, TransformStamped, invert, quaternion_matrix, slerp

S = 1_000_000_000
C45 = math.cos(math.pi / 4)
ID = (0.0, 0.0, 0.0, 1.0)
YAW90 = (0.0, 0.0, C45, C45)  # (x, y, z, w): 90 degrees about +z


def tf(parent: str, child: str, stamp_ns: int, t: tuple[float, float, float],
       q: tuple[float, float, float, float] = ID) -> TransformStamped:
    return TransformStamped(parent, child, stamp_ns, np.array(t, np.float64), np.array(q, np.float64))


def rz(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.fixture
def buf() -> TfBuffer:
    """odom -> base_link (dynamic: at 0 s at the origin, at 1 s at x = 2 turned 90 deg left)
    -> velodyne (static: 0.5 m ahead, 1 m up) and -> camera (static, turned 90 deg)."""
    b = TfBuffer(history_s=10.0, tolerance_s=0.1)
    b.add([tf("odom", "base_link", 0, (0.0, 0.0, 0.0)), tf("odom", "base_link", S, (2.0, 0.0, 0.0), YAW90)])
    b.add([tf("base_link", "velodyne", 0, (0.5, 0.0, 1.0)), tf("base_link", "camera", 0, (0.2, 0.1, 0.3), YAW90)],
          static=True)
    return b


def test_chain_lookup_interpolates_translation_and_slerps_rotation(buf: TfBuffer) -> None:
    # at 0.5 s the base is at (1, 0, 0) turned 45 deg: velodyne = (1 + 0.5 cos 45, 0.5 sin 45, 1)
    T = buf.lookup("odom", "velodyne", S // 2)
    np.testing.assert_allclose(T[:3, 3], (1.3535533906, 0.3535533906, 1.0), atol=1e-9)
    np.testing.assert_allclose(T[:3, :3], rz(45.0), atol=1e-12)
    # at 0.25 s: (0.5, 0, 0) turned 22.5 deg: velodyne = (0.5 + 0.5 cos 22.5, 0.5 sin 22.5, 1)
    R, t = buf.lookup_rt("odom", "velodyne", S // 4)
    np.testing.assert_allclose(t, (0.9619397663, 0.1913417162, 1.0), atol=1e-9)
    np.testing.assert_allclose(R, rz(22.5), atol=1e-12)
    np.testing.assert_array_equal(T[3], (0, 0, 0, 1))


def test_samples_are_returned_exactly_and_the_inverse_direction_inverts(buf: TfBuffer) -> None:
    np.testing.assert_allclose(invert(buf.lookup("odom", "base_link", S)) @ buf.lookup("odom", "base_link", S),
                               np.eye(4), atol=1e-12)
    T1 = buf.lookup("odom", "base_link", S)
    np.testing.assert_allclose(T1[:3, :3], rz(90.0), atol=1e-12)
    np.testing.assert_allclose(T1[:3, 3], (2.0, 0.0, 0.0))
    Tv = buf.lookup("odom", "velodyne", 123_456_789)
    np.testing.assert_allclose(buf.lookup("velodyne", "odom", 123_456_789) @ Tv, np.eye(4), atol=1e-12)


def test_sibling_frames_through_static_edges_at_any_stamp(buf: TfBuffer) -> None:
    for stamp in (0, 50 * S, -5 * S):  # no dynamic edge on the path: no history limit
        T = buf.lookup("velodyne", "camera", stamp)
        np.testing.assert_allclose(T[:3, 3], (-0.3, 0.1, -0.7), atol=1e-12)
        np.testing.assert_allclose(T[:3, :3], rz(90.0), atol=1e-12)


def test_stamps_within_tolerance_use_the_end_samples_and_beyond_it_raise(buf: TfBuffer) -> None:
    np.testing.assert_allclose(buf.lookup("odom", "base_link", S + S // 20)[:3, 3], (2.0, 0.0, 0.0))
    np.testing.assert_allclose(buf.lookup("odom", "base_link", -S // 20)[:3, 3], (0.0, 0.0, 0.0))
    for stamp in (S + S // 5, -S // 5):
        with pytest.raises(TransformError) as e:
            buf.lookup("odom", "velodyne", stamp)
        assert e.value.kind == "extrapolation"


def test_unknown_and_disconnected_frames_raise_a_lookup_error(buf: TfBuffer) -> None:
    with pytest.raises(LookupError) as e:
        buf.lookup("odom", "nowhere", 0)
    assert isinstance(e.value, TransformError) and e.value.kind == "unknown_frame"
    buf.add([tf("map", "other", 0, (0.0, 0.0, 0.0))], static=True)
    with pytest.raises(TransformError) as e2:
        buf.lookup("odom", "other", 0)
    assert e2.value.kind == "disconnected"


def test_history_is_bounded_per_edge() -> None:
    b = TfBuffer(history_s=1.0, tolerance_s=0.0)
    b.add(tf("odom", "base_link", k * S, (float(k), 0.0, 0.0)) for k in range(6))
    np.testing.assert_allclose(b.lookup("odom", "base_link", 4 * S + S // 2)[:3, 3], (4.5, 0.0, 0.0))
    with pytest.raises(TransformError):
        b.lookup("odom", "base_link", S // 2)  # dropped: more than 1 s behind the newest sample (5 s)


def test_out_of_order_and_repeated_samples() -> None:
    b = TfBuffer()
    b.add([tf("odom", "base_link", S, (4.0, 0.0, 0.0)), tf("odom", "base_link", 0, (0.0, 0.0, 0.0)),
           tf("odom", "base_link", S, (2.0, 0.0, 0.0))])  # the re-sent 1 s sample replaces the first
    np.testing.assert_allclose(b.lookup("odom", "base_link", S // 4)[:3, 3], (0.5, 0.0, 0.0))


def test_slerp_takes_the_short_way_for_a_sign_flipped_quaternion() -> None:
    b = TfBuffer()
    b.add([tf("odom", "base_link", 0, (0.0, 0.0, 0.0)),
           tf("odom", "base_link", S, (0.0, 0.0, 0.0), (0.0, 0.0, -C45, -C45))])  # -q: also 90 deg
    np.testing.assert_allclose(b.lookup("odom", "base_link", S // 2)[:3, :3], rz(45.0), atol=1e-12)
    np.testing.assert_allclose(slerp(np.array(ID), np.array(YAW90), 1.0), YAW90, atol=1e-12)


def test_reparenting_replaces_the_edge_and_static_overrides_dynamic(buf: TfBuffer) -> None:
    buf.add([tf("base_link", "velodyne", 5 * S, (0.0, 0.0, 2.0))])  # now dynamic, one sample at 5 s
    with pytest.raises(TransformError):
        buf.lookup("base_link", "velodyne", 0)
    buf.add([tf("odom", "velodyne", 0, (9.0, 0.0, 0.0))], static=True)  # moved under odom
    # base_link at 1 s: at (2, 0, 0) turned 90 deg, so odom's (9, 0, 0) lies 7 m to its right
    np.testing.assert_allclose(buf.lookup("base_link", "velodyne", S)[:3, 3], (0.0, -7.0, 0.0), atol=1e-12)
    assert buf.frames() == {"odom", "base_link", "velodyne", "camera"}


def test_bad_transforms_are_refused() -> None:
    b = TfBuffer()
    for bad in (tf("a", "a", 0, (0.0, 0.0, 0.0)), tf("", "a", 0, (0.0, 0.0, 0.0)),
                tf("a", "b", 0, (math.nan, 0.0, 0.0)), tf("a", "b", 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))):
        with pytest.raises(ValueError):
            b.add([bad])
    with pytest.raises(ValueError):
        TfBuffer(history_s=0.0)
    with pytest.raises(ValueError):
        quaternion_matrix((0.0, 0.0, 0.0, 0.0))


def test_decoded_tf_messages_feed_the_buffer() -> None:
    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types

    def stamped(parent: str, child: str, sec: int, x: float, q: tuple[float, float, float, float]) -> object:
        return T["geometry_msgs/msg/TransformStamped"](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=0),
                                            frame_id=parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=x, y=0.0, z=0.0),
                rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))

    def raw(*items: Any) -> bytes:
        return bytes(ts.serialize_cdr(T["tf2_msgs/msg/TFMessage"](transforms=list(items)), "tf2_msgs/msg/TFMessage"))

    b = TfBuffer()
    b.add(convert.decode_tf_message(raw(stamped("odom", "base_link", 100, 0.0, ID),
                                        stamped("odom", "base_link", 101, 2.0, YAW90))))
    b.add(convert.decode_tf_message(raw(stamped("base_link", "velodyne", 0, 0.5, ID))), static=True)
    np.testing.assert_allclose(b.lookup("odom", "velodyne", 100 * S + S // 2)[:3, 3], (1.3535533906, 0.3535533906, 0),
                               atol=1e-9)
