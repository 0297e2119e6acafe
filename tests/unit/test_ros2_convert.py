"""common/ros2/convert.py and gridmaps.py: CDR built and read back with rosbags' own serialize_cdr /
deserialize_cdr; grid layouts checked by a single marker against the written ROS conventions."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from common import messages
from common.errors import DecodeError
from common.geometry import rot_z
from common.messages import GridMap
from common.ros2 import convert, gridmaps
from common.ros2.typestore import GRIDMAP_INFO_MSG, GRIDMAP_MSG

TS = get_typestore(Stores.ROS2_JAZZY)
TS.register({**get_types_from_msg(GRIDMAP_INFO_MSG, "grid_map_msgs/msg/GridMapInfo"),
             **get_types_from_msg(GRIDMAP_MSG, "grid_map_msgs/msg/GridMap")})
T = TS.types
PC2, IMG = "sensor_msgs/msg/PointCloud2", "sensor_msgs/msg/Image"
STAMP = 1_700_000_000 * 10**9 + 250_000_000


def cdr(msg: Any, typename: str, little_endian: bool = True) -> bytes:
    return bytes(TS.serialize_cdr(msg, typename, little_endian=little_endian))


def header(frame: str = "velodyne", stamp_ns: int = STAMP) -> Any:
    t = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    return T["std_msgs/msg/Header"](stamp=t, frame_id=frame)


# --- PointCloud2 ------------------------------------------------------------------------------------


def cloud_msg(cols: dict[str, np.ndarray], offsets: dict[str, int], point_step: int, height: int = 1,
              row_pad: int = 0, big_endian: bool = False, frame: str = "velodyne") -> Any:
    """A PointCloud2 with the given columns (their dtypes give the datatypes) at the given offsets."""
    codes = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}
    n = len(next(iter(cols.values())))
    width = n // height
    rec = np.zeros((n, point_step), np.uint8)
    fields = []
    for name, a in cols.items():
        dt = a.dtype.newbyteorder(">" if big_endian else "<")
        rec[:, offsets[name]:offsets[name] + dt.itemsize] = a.astype(dt).view(np.uint8).reshape(n, dt.itemsize)
        fields.append(T["sensor_msgs/msg/PointField"](name=name, offset=offsets[name],
                                                      datatype=codes[a.dtype.str[1:]], count=1))
    rows = np.concatenate([rec.reshape(height, width * point_step), np.full((height, row_pad), 0xAB, np.uint8)],
                          axis=1)
    return T[PC2](header=header(frame), height=height, width=width, fields=fields, is_bigendian=big_endian,
                  point_step=point_step, row_step=width * point_step + row_pad, data=rows.ravel(), is_dense=False)


@pytest.fixture(scope="module")
def xyz() -> np.ndarray:
    rng = np.random.default_rng(7)
    return rng.uniform(-50, 50, (200, 3))


def test_float32_xyz_intensity_ring_with_point_and_row_padding(xyz: np.ndarray) -> None:
    pts = xyz.astype(np.float32)
    pts[[3, 50], 1] = np.nan  # "no return" rows
    intensity = np.arange(200, dtype=np.float32) * 0.5
    ring = (np.arange(200) % 16).astype(np.uint16)
    msg = cloud_msg({"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], "intensity": intensity, "ring": ring},
                    {"x": 0, "y": 4, "z": 8, "intensity": 16, "ring": 20}, 32, height=2, row_pad=12)
    c = convert.decode_pointcloud2(cdr(msg, PC2))
    keep = np.isfinite(pts).all(axis=1)
    np.testing.assert_array_equal(c.points, pts[keep])
    np.testing.assert_array_equal(c.intensity, intensity[keep])
    assert (c.stamp_ns, c.frame_id, c.shape, c.points.dtype.str) == (STAMP, "velodyne", (2, 100), "<f4")
    kept = convert.decode_pointcloud2(cdr(msg, PC2), drop_nonfinite=False)
    assert len(kept.points) == 200 and np.isnan(kept.points[[3, 50], 1]).all()


def test_float64_xyz_in_permuted_order_without_intensity(xyz: np.ndarray) -> None:
    msg = cloud_msg({"z": xyz[:, 2], "x": xyz[:, 0], "y": xyz[:, 1]}, {"z": 0, "x": 8, "y": 16}, 28)
    c = convert.decode_pointcloud2(cdr(msg, PC2))
    np.testing.assert_array_equal(c.points, xyz.astype(np.float32))
    assert c.intensity is None


def test_organised_16_by_1800_cloud_is_read_row_by_row() -> None:
    h, w = 16, 1800
    ring, col = np.divmod(np.arange(h * w), w)
    pts = np.stack([col * 0.01, ring * 1.0, -ring * 0.5], axis=1).astype(np.float32)
    pts[5] = np.nan
    msg = cloud_msg({"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]}, {"x": 0, "y": 4, "z": 8}, 16, height=h,
                    row_pad=8)
    c = convert.decode_pointcloud2(cdr(msg, PC2), drop_nonfinite=False)
    assert c.shape == (16, 1800) and len(c.points) == h * w
    np.testing.assert_array_equal(c.points[1800 * 3 + 17], np.array([0.17, 3.0, -1.5], np.float32))  # row 3, column 17
    np.testing.assert_array_equal(c.points, pts)
    assert len(convert.decode_pointcloud2(cdr(msg, PC2)).points) == h * w - 1


def test_big_endian_flag_is_honoured_and_big_endian_cdr_is_read(xyz: np.ndarray) -> None:
    cols = {"x": xyz[:, 0].astype(np.float32), "y": xyz[:, 1].astype(np.float32), "z": xyz[:, 2].astype(np.float32)}
    be = cloud_msg(cols, {"x": 0, "y": 4, "z": 8}, 12, big_endian=True)
    for raw in (cdr(be, PC2), cdr(be, PC2, little_endian=False)):
        np.testing.assert_array_equal(convert.decode_pointcloud2(raw).points, xyz.astype(np.float32))
    be.is_bigendian = False  # the same bytes read as little-endian are other numbers
    wrong = convert.decode_pointcloud2(cdr(be, PC2), drop_nonfinite=False).points
    assert not np.array_equal(wrong, xyz.astype(np.float32))


def test_point_cloud_message_round_trips_through_our_codec(xyz: np.ndarray) -> None:
    msg = cloud_msg({"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "intensity": np.ones(200, np.float32)},
                    {"x": 0, "y": 8, "z": 16, "intensity": 24}, 32)
    pc = convert.point_cloud(convert.decode_pointcloud2(cdr(msg, PC2)), rot_z(0.3), "vlp16")
    back = messages.decode(messages.encode(pc), messages.PointCloud)
    np.testing.assert_array_equal(back.points, xyz.astype(np.float32))
    np.testing.assert_array_equal(back.T_odom_sensor, rot_z(0.3))
    assert (back.sensor, back.kind, back.frame_id, back.stamp_ns) == ("vlp16", "lidar", "velodyne", STAMP)


def _xyz_msg(n: int = 4) -> Any:
    a = np.ones(n, np.float32)
    return cloud_msg({"x": a, "y": a, "z": a}, {"x": 0, "y": 4, "z": 8}, 12)


def _bad_clouds() -> dict[str, tuple[bytes, str]]:
    a = np.ones(4, np.float32)
    no_z = cloud_msg({"x": a, "y": a}, {"x": 0, "y": 4}, 12)
    int_x = cloud_msg({"x": a.astype(np.int16), "y": a, "z": a}, {"x": 0, "y": 4, "z": 8}, 12)
    short = _xyz_msg()
    short.data = short.data[:-5]
    overrun = _xyz_msg()
    overrun.fields[2].offset = 10
    unknown = _xyz_msg()
    unknown.fields[0].datatype = 9
    raw = cdr(_xyz_msg(), PC2)
    img = T[IMG](header=header(), height=1, width=1, encoding="rgb8", is_bigendian=0, step=3,
                 data=np.zeros(3, np.uint8))
    return {"missing z": (cdr(no_z, PC2), "field"), "int16 x": (cdr(int_x, PC2), "dtype"),
            "data short": (cdr(short, PC2), "shape"), "field overruns point_step": (cdr(overrun, PC2), "shape"),
            "unknown datatype": (cdr(unknown, PC2), "dtype"), "truncated cdr": (raw[:-7], "cdr"),
            "trailing bytes": (raw + bytes(8), "cdr"), "empty": (b"", "cdr"),
            "garbage": (b"\x07\x01" + bytes(30), "cdr"), "an Image": (cdr(img, IMG), "cdr")}


@pytest.mark.parametrize("case", list(_bad_clouds()))
def test_bad_pointclouds_raise_decode_error_naming_the_problem(case: str) -> None:
    raw, kind = _bad_clouds()[case]
    with pytest.raises(DecodeError) as e:
        convert.decode_pointcloud2(raw)
    assert e.value.kind == kind, str(e.value)


def test_a_non_bytes_payload_is_a_decode_error() -> None:
    with pytest.raises(DecodeError):
        convert.decode_pointcloud2(None)  # type: ignore[arg-type]


# --- Image and CameraInfo ---------------------------------------------------------------------------


def image_msg(encoding: str, pixels: np.ndarray, pad: int = 0, big_endian: bool = False) -> Any:
    """An Image whose rows are ``pixels`` (H, W[, C]) in ``encoding``'s byte layout plus ``pad`` bytes."""
    h, w = pixels.shape[:2]
    if big_endian:
        pixels = pixels.astype(pixels.dtype.newbyteorder(">"))
    rows = pixels.reshape(h, -1).view(np.uint8).reshape(h, -1)
    rows = np.concatenate([rows, np.full((h, pad), 7, np.uint8)], axis=1)
    return T[IMG](header=header("cam_optical"), height=h, width=w, encoding=encoding, is_bigendian=big_endian,
                  step=rows.shape[1], data=rows.ravel())


@pytest.fixture(scope="module")
def rgb() -> np.ndarray:
    return np.random.default_rng(3).integers(0, 256, (4, 5, 3), dtype=np.uint8)


def test_rgb8_with_row_padding(rgb: np.ndarray) -> None:
    im = convert.decode_image(cdr(image_msg("rgb8", rgb, pad=1), IMG))
    np.testing.assert_array_equal(im.rgb, rgb)
    assert (im.depth, im.frame_id, im.stamp_ns) == (None, "cam_optical", STAMP)


def test_bgr8_is_swapped_to_rgb_and_mono8_copied_to_three_channels(rgb: np.ndarray) -> None:
    im = convert.decode_image(cdr(image_msg("bgr8", rgb[..., ::-1].copy(), pad=3), IMG))
    np.testing.assert_array_equal(im.rgb, rgb)
    grey = rgb[..., 0].copy()
    im = convert.decode_image(cdr(image_msg("mono8", grey, pad=2), IMG))
    np.testing.assert_array_equal(im.rgb, np.stack([grey] * 3, axis=2))


def test_32fc1_metres_with_zero_and_non_finite_as_nan() -> None:
    d = np.array([[1.5, 0.0, np.nan], [np.inf, -np.inf, 0.25]], np.float32)
    im = convert.decode_image(cdr(image_msg("32FC1", d, pad=4), IMG))
    np.testing.assert_array_equal(im.depth, [[1.5, np.nan, np.nan], [np.nan, np.nan, 0.25]])
    assert im.rgb is None and im.depth.dtype == np.float32  # type: ignore[union-attr]


@pytest.mark.parametrize("big_endian", [False, True])
def test_16uc1_millimetres_to_metres(big_endian: bool) -> None:
    d = np.array([[1500, 0], [65535, 1]], np.uint16)
    im = convert.decode_image(cdr(image_msg("16UC1", d, pad=2, big_endian=big_endian), IMG))
    np.testing.assert_allclose(im.depth, [[1.5, np.nan], [65.535, 0.001]], rtol=1e-6)  # type: ignore[arg-type]


def test_bad_images_raise_decode_error(rgb: np.ndarray) -> None:
    short = image_msg("rgb8", rgb)
    short.data = short.data[:-1]
    narrow = image_msg("rgb8", rgb)
    narrow.step = 14  # < width 5 x 3 bytes
    narrow.data = narrow.data[:14 * 4]
    cases = {"encoding": image_msg("yuv422", rgb[..., :2].copy()), "shape": short}
    for kind, msg in {**cases, "shape ": narrow}.items():
        with pytest.raises(DecodeError) as e:
            convert.decode_image(cdr(msg, IMG))
        assert e.value.kind == kind.strip()
    with pytest.raises(DecodeError):
        convert.decode_image(cdr(image_msg("rgb8", rgb), IMG)[:-3])


def camera_info_msg(k: list[float], d: list[float], model: str = "plumb_bob", w: int = 5, h: int = 4) -> Any:
    return T["sensor_msgs/msg/CameraInfo"](
        header=header("cam_optical"), height=h, width=w, distortion_model=model, d=np.array(d, np.float64),
        k=np.array(k, np.float64), r=np.eye(3).ravel(), p=np.zeros(12), binning_x=0, binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))


K_LIST = [400.0, 0.0, 2.5, 0.0, 410.0, 1.5, 0.0, 0.0, 1.0]


def test_camera_info_intrinsics_and_image_message(rgb: np.ndarray) -> None:
    info = convert.decode_camera_info(cdr(camera_info_msg(K_LIST, [0.1, -0.2, 0.001, 0.002, 0.03]),
                                          "sensor_msgs/msg/CameraInfo"))
    assert (info.fx, info.fy, info.cx, info.cy, info.width, info.height, info.frame_id) == \
        (400.0, 410.0, 2.5, 1.5, 5, 4, "cam_optical")
    np.testing.assert_array_equal(info.K, np.array(K_LIST).reshape(3, 3))
    np.testing.assert_array_equal(info.dist, [0.1, -0.2, 0.001, 0.002, 0.03])
    color = convert.decode_image(cdr(image_msg("rgb8", rgb), IMG))
    depth = convert.decode_image(cdr(image_msg("16UC1", np.full((4, 5), 2000, np.uint16)), IMG))
    msg = convert.image_message(color, info, np.eye(4), "front", depth)
    back = messages.decode(messages.encode(msg), messages.Image)
    np.testing.assert_array_equal(back.rgb, rgb)
    np.testing.assert_array_equal(back.depth, np.full((4, 5), 2.0, np.float32))
    np.testing.assert_array_equal(back.K, info.K)
    with pytest.raises(DecodeError):  # CameraInfo of another size
        convert.image_message(color, convert.decode_camera_info(cdr(camera_info_msg(K_LIST, [], w=6),
                                                                   "sensor_msgs/msg/CameraInfo")), np.eye(4), "f")


def test_empty_and_zero_tail_rational_distortion_are_plumb_bob() -> None:
    ci = "sensor_msgs/msg/CameraInfo"
    np.testing.assert_array_equal(convert.decode_camera_info(cdr(camera_info_msg(K_LIST, []), ci)).dist, np.zeros(5))
    rp = convert.decode_camera_info(cdr(camera_info_msg(K_LIST, [1, 2, 3, 4, 5, 0, 0, 0], "rational_polynomial"), ci))
    np.testing.assert_array_equal(rp.dist, [1, 2, 3, 4, 5])


@pytest.mark.parametrize("k,d,model,kind", [
    ([0.0] * 9, [], "plumb_bob", "uncalibrated"),
    ([400.0, 0, 2.5, 0, math.nan, 1.5, 0, 0, 1], [], "plumb_bob", "uncalibrated"),
    (K_LIST, [0.1, 0.2, 0.3, 0.4], "equidistant", "distortion"),
    (K_LIST, [1, 2, 3, 4, 5, 6, 0, 0], "rational_polynomial", "distortion"),
])
def test_bad_camera_info_raises_decode_error(k: list[float], d: list[float], model: str, kind: str) -> None:
    with pytest.raises(DecodeError) as e:
        convert.decode_camera_info(cdr(camera_info_msg(k, d, model), "sensor_msgs/msg/CameraInfo"))
    assert e.value.kind == kind


# --- Odometry and TF --------------------------------------------------------------------------------


def pose_msg(t: tuple[float, float, float], q: tuple[float, float, float, float]) -> Any:
    return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=t[0], y=t[1], z=t[2]),
                                       orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))


def odom_msg(q: tuple[float, float, float, float], cov: np.ndarray) -> Any:
    v3 = T["geometry_msgs/msg/Vector3"]
    twist = T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](linear=v3(x=1.0, y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=0.2)),
        covariance=np.zeros(36))
    return T["nav_msgs/msg/Odometry"](
        header=header("odom"), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose_msg((1.0, 2.0, 3.0), q), covariance=cov),
        twist=twist)


def test_odometry_pose_covariance_twist_and_child_frame() -> None:
    s = math.sin(math.pi / 4)
    cov = np.diag([0.1, 0.2, 0.3, 0.01, 0.02, 0.03]).ravel()
    o = convert.decode_odometry(cdr(odom_msg((0.0, 0.0, s, s), cov), "nav_msgs/msg/Odometry"))
    expected = rot_z(math.pi / 2)
    expected[:3, 3] = (1.0, 2.0, 3.0)
    np.testing.assert_allclose(o.odometry.T_odom_base, expected, atol=1e-12)
    np.testing.assert_array_equal(o.odometry.cov, cov.reshape(6, 6))
    np.testing.assert_array_equal(o.odometry.twist, [1.0, 0, 0, 0, 0, 0.2])
    assert (o.child_frame_id, o.odometry.frame_id, o.odometry.stamp_ns) == ("base_link", "odom", STAMP)
    messages.decode(messages.encode(o.odometry), messages.Odometry)  # valid on our wire (rigid pose)
    unknown = convert.decode_odometry(cdr(odom_msg((0.0, 0.0, 0.0, 2.0), np.zeros(36)), "nav_msgs/msg/Odometry"))
    assert unknown.odometry.cov is None
    np.testing.assert_allclose(unknown.odometry.T_odom_base[:3, :3], np.eye(3))  # normalised quaternion


def test_odometry_with_a_zero_quaternion_is_rejected() -> None:
    with pytest.raises(DecodeError) as e:
        convert.decode_odometry(cdr(odom_msg((0.0, 0.0, 0.0, 0.0), np.zeros(36)), "nav_msgs/msg/Odometry"))
    assert e.value.kind == "pose"


def tf_msg(*items: tuple[str, str, int, tuple[float, float, float], tuple[float, float, float, float]]) -> bytes:
    v3, q4 = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    tfs = [T["geometry_msgs/msg/TransformStamped"](
        header=header(p, s), child_frame_id=c,
        transform=T["geometry_msgs/msg/Transform"](translation=v3(x=t[0], y=t[1], z=t[2]),
                                                   rotation=q4(x=q[0], y=q[1], z=q[2], w=q[3])))
        for p, c, s, t, q in items]
    return cdr(T["tf2_msgs/msg/TFMessage"](transforms=tfs), "tf2_msgs/msg/TFMessage")


def test_tf_message_to_tuples() -> None:
    raw = tf_msg(("odom", "base_link", 5, (1.0, 2.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
                 ("/base_link", "/velodyne", 0, (0.5, 0.0, 1.0), (0.0, 0.0, 0.0, 2.0)))
    out = convert.decode_tf_message(raw)
    assert [(t.parent, t.child, t.stamp_ns) for t in out] == [("odom", "base_link", 5), ("base_link", "velodyne", 0)]
    np.testing.assert_array_equal(out[0].translation, (1.0, 2.0, 0.0))
    np.testing.assert_array_equal(out[1].quaternion, (0.0, 0.0, 0.0, 1.0))  # normalised


@pytest.mark.parametrize("item,kind", [
    (("odom", "base_link", 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)), "pose"),
    (("odom", "base_link", 0, (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)), "pose"),
    (("odom", "odom", 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)), "frame"),
    (("", "base_link", 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)), "frame"),
])
def test_bad_transforms_are_rejected(item: Any, kind: str) -> None:
    with pytest.raises(DecodeError) as e:
        convert.decode_tf_message(tf_msg(item))
    assert e.value.kind == kind


def test_decoders_dispatch_by_type_name() -> None:
    assert convert.DECODERS[PC2] is convert.decode_pointcloud2
    assert set(convert.DECODERS) == {PC2, IMG, "sensor_msgs/msg/CameraInfo", "nav_msgs/msg/Odometry",
                                     "tf2_msgs/msg/TFMessage"}


# --- grids: a single asymmetric marker on a 5 x 3 grid ----------------------------------------------

NX, NY, RES = 5, 3, 0.5
ORIGIN = (10.0, -2.0)  # centre of cell [0, 0] (docs/conventions.md)
MARK = (3, 0)  # its centre: ORIGIN + (3, 0) * RES, written out by hand
MARK_XY = (11.5, -2.0)
UNKNOWN = (0, 2)
UNKNOWN_XY = (10.0, -1.0)


def marker_map() -> GridMap:
    t = np.ones((NX, NY), np.float32)
    t[MARK] = 0.25
    t[UNKNOWN] = np.nan
    elev = np.zeros((NX, NY), np.float32)
    elev[4, 2] = 7.0  # the +x/+y corner cell: centre (12.0, -1.0)
    return GridMap(STAMP, "odom", RES, ORIGIN, (NX, NY), (11.0, -1.5), 3, {"t_fused": t, "elevation": elev})


def test_occupancy_grid_is_x_fastest_from_the_lower_left_corner() -> None:
    raw = gridmaps.encode_occupancy_grid(marker_map())
    m: Any = TS.deserialize_cdr(raw, "nav_msgs/msg/OccupancyGrid")
    assert (m.info.width, m.info.height, m.info.resolution) == (NX, NY, RES)
    assert (m.info.origin.position.x, m.info.origin.position.y) == (9.75, -2.25)  # lower-left corner
    assert (m.info.origin.orientation.w, m.header.frame_id) == (1.0, "odom")
    data = np.asarray(m.data)
    assert sorted(set(data.tolist())) == [-1, 0, 75]

    def world(k: int) -> tuple[float, float]:  # the cell centre of data[k] by the OccupancyGrid convention
        return (m.info.origin.position.x + (k % m.info.width + 0.5) * RES,
                m.info.origin.position.y + (k // m.info.width + 0.5) * RES)

    assert world(int(np.flatnonzero(data == 75)[0])) == MARK_XY
    assert world(int(np.flatnonzero(data == -1)[0])) == UNKNOWN_XY
    assert bytes(TS.serialize_cdr(m, "nav_msgs/msg/OccupancyGrid")) == raw  # byte-identical in rosbags


def test_occupancy_grid_decodes_back_to_our_indexing() -> None:
    g = gridmaps.decode_occupancy_grid(gridmaps.encode_occupancy_grid(marker_map()))
    assert g.values.shape == (NX, NY) and g.values[MARK] == 75 and g.values[UNKNOWN] == -1
    assert g.cell0_center_xy == ORIGIN and (g.stamp_ns, g.frame_id, g.resolution) == (STAMP, "odom", RES)
    other = gridmaps.decode_occupancy_grid(gridmaps.encode_occupancy_grid(marker_map(), "elevation", "map"))
    assert other.frame_id == "map" and other.values[4, 2] == 0 and other.values[0, 0] == 100


def test_occupancy_values_rounding_clipping_and_unknown() -> None:
    t = np.array([0.0, 1.0, 0.5, 0.125, 1.2, -0.1, np.nan, 0.994])
    np.testing.assert_array_equal(gridmaps.occupancy_values(t), [100, 0, 50, 88, 0, 100, -1, 1])


def test_grid_map_is_column_major_from_the_plus_x_plus_y_corner() -> None:
    raw = gridmaps.encode_grid_map(marker_map())
    m: Any = TS.deserialize_cdr(raw, "grid_map_msgs/msg/GridMap")
    assert list(m.layers) == ["t_fused", "elevation"] and list(m.basic_layers) == ["elevation"]
    assert (m.info.length_x, m.info.length_y, m.info.resolution) == (2.5, 1.5, RES)
    # the map covers x in [9.75, 12.25], y in [-2.25, -0.75]: its centre
    assert (m.info.pose.position.x, m.info.pose.position.y, m.info.pose.orientation.w) == (11.0, -1.5, 1.0)
    assert (m.outer_start_index, m.inner_start_index) == (0, 0)
    for arr in m.data:
        assert [(d.label, d.size, d.stride) for d in arr.layout.dim] == [("column_index", NY, NX * NY),
                                                                       ("row_index", NX, NX)]
        assert arr.layout.data_offset == 0

    def world(k: int) -> tuple[float, float]:  # grid_map: (0, 0) at +x/+y, column-major (row index fastest)
        rows = m.data[0].layout.dim[1].size
        i, j = k % rows, k // rows
        return (m.info.pose.position.x + m.info.length_x / 2 - (i + 0.5) * RES,
                m.info.pose.position.y + m.info.length_y / 2 - (j + 0.5) * RES)

    t, elev = np.asarray(m.data[0].data), np.asarray(m.data[1].data)
    assert world(int(np.flatnonzero(t == 0.25)[0])) == MARK_XY
    assert world(int(np.flatnonzero(np.isnan(t))[0])) == UNKNOWN_XY
    assert int(np.flatnonzero(elev == 7.0)[0]) == 0 and world(0) == (12.0, -1.0)
    np.testing.assert_array_equal(t, marker_map().layers["t_fused"][::-1, ::-1].T.ravel())  # ros2.md's formula
    assert bytes(TS.serialize_cdr(m, "grid_map_msgs/msg/GridMap")) == raw


def test_grid_map_round_trip_to_our_message() -> None:
    src = marker_map()
    g = gridmaps.decode_grid_map(gridmaps.encode_grid_map(src))
    assert (g.shape, g.origin_xy, g.resolution, g.frame_id, g.stamp_ns) == ((NX, NY), ORIGIN, RES, "odom", STAMP)
    for name, a in src.layers.items():
        np.testing.assert_array_equal(g.layers[name], a)
    back = messages.decode(messages.encode(g.to_gridmap(seq=4)), messages.GridMap)
    assert back.origin == ORIGIN and back.shape == (NX, NY) and back.seq == 4
    only = gridmaps.decode_grid_map(gridmaps.encode_grid_map(src, ["elevation"]))
    assert list(only.layers) == ["elevation"]


def grid_map_msg(arrays: list[tuple[list[tuple[str, int, int]], np.ndarray]], names: list[str] | None = None,
                 length: tuple[float, float] = (NX * RES, NY * RES), start: tuple[int, int] = (0, 0),
                 res: float = RES) -> bytes:
    dim, lay = T["std_msgs/msg/MultiArrayDimension"], T["std_msgs/msg/MultiArrayLayout"]
    data = [T["std_msgs/msg/Float32MultiArray"](layout=lay(dim=[dim(label=a, size=b, stride=c) for a, b, c in dims],
                                                           data_offset=0), data=np.asarray(v, np.float32))
            for dims, v in arrays]
    info = T["grid_map_msgs/msg/GridMapInfo"](resolution=res, length_x=length[0], length_y=length[1],
                                              pose=pose_msg((11.0, -1.5, 0.0), (0.0, 0.0, 0.0, 1.0)))
    msg = T["grid_map_msgs/msg/GridMap"](header=header("odom"), info=info,
                                         layers=names if names is not None else [f"l{i}" for i in range(len(data))],
                                         basic_layers=[], data=data, outer_start_index=start[0],
                                         inner_start_index=start[1])
    return cdr(msg, "grid_map_msgs/msg/GridMap")


COL_MAJOR = [("column_index", NY, NX * NY), ("row_index", NX, NX)]
OURS = np.arange(NX * NY, dtype=np.float32).reshape(NX, NY)  # our [ix, iy] layer
GM = OURS[::-1, ::-1]  # grid_map's matrix: rows from +x, columns from +y


def test_grid_map_circular_buffer_start_indices_are_undone() -> None:
    si, sj = 2, 1
    storage = np.roll(GM, (si, sj), axis=(0, 1))  # grid_map: matrix (i, j) lives at storage (i + si, j + sj)
    g = gridmaps.decode_grid_map(grid_map_msg([(COL_MAJOR, storage.T.ravel())], start=(si, sj)))
    np.testing.assert_array_equal(g.layers["l0"], OURS)


def test_grid_map_row_major_layout_is_read_too() -> None:
    row_major = [("row_index", NX, NX * NY), ("column_index", NY, NY)]
    g = gridmaps.decode_grid_map(grid_map_msg([(row_major, GM.ravel())]))
    np.testing.assert_array_equal(g.layers["l0"], OURS)


@pytest.mark.parametrize("case,kind", [
    ("labels", "layout"), ("size", "shape"), ("names", "shape"), ("length", "shape"), ("shapes", "shape"),
    ("resolution", "geometry"), ("truncated", "cdr"), ("occupancy grid", "cdr"),
])
def test_bad_grid_maps_raise_decode_error(case: str, kind: str) -> None:
    good = (COL_MAJOR, GM.T.ravel())
    raw = {
        "labels": lambda: grid_map_msg([([("x", NY, NX * NY), ("y", NX, NX)], GM.T.ravel())]),
        "size": lambda: grid_map_msg([(COL_MAJOR, GM.T.ravel()[:-1])]),
        "names": lambda: grid_map_msg([good], names=["a", "b"]),
        "length": lambda: grid_map_msg([good], length=(3.0, 1.5)),
        "shapes": lambda: grid_map_msg([good, ([("column_index", 1, NX), ("row_index", NX, NX)], np.zeros(NX))]),
        "resolution": lambda: grid_map_msg([good], res=0.0),
        "truncated": lambda: gridmaps.encode_grid_map(marker_map())[:-9],
        "occupancy grid": lambda: gridmaps.encode_occupancy_grid(marker_map()),
    }[case]()
    with pytest.raises(DecodeError) as e:
        gridmaps.decode_grid_map(raw)
    assert e.value.kind == kind, str(e.value)


def test_bad_occupancy_grids_raise_decode_error() -> None:
    m: Any = TS.deserialize_cdr(gridmaps.encode_occupancy_grid(marker_map()), "nav_msgs/msg/OccupancyGrid")
    m.info.width = 4
    with pytest.raises(DecodeError) as e:
        gridmaps.decode_occupancy_grid(cdr(m, "nav_msgs/msg/OccupancyGrid"))
    assert e.value.kind == "shape"
    with pytest.raises(DecodeError):
        gridmaps.decode_occupancy_grid(gridmaps.encode_grid_map(marker_map()))


def test_encoders_refuse_a_missing_layer() -> None:
    with pytest.raises(ValueError, match="no layer"):
        gridmaps.encode_occupancy_grid(marker_map(), "t_geometric")
    with pytest.raises(ValueError, match="no layer"):
        gridmaps.encode_grid_map(marker_map(), ["t_fused", "class_id"])


ID4 = (0.0, 0.0, 0.0, 1.0)


def _valid_payloads() -> dict[str, bytes]:
    s = math.sin(math.pi / 8)
    return {
        "pointcloud2": cdr(_xyz_msg(), PC2),
        "image": cdr(image_msg("16UC1", np.full((2, 3), 900, np.uint16), pad=2), IMG),
        "camera_info": cdr(camera_info_msg(K_LIST, [0.1, 0, 0, 0, 0]), "sensor_msgs/msg/CameraInfo"),
        "odometry": cdr(odom_msg((0.0, 0.0, s, math.cos(math.pi / 8)), np.eye(6).ravel()), "nav_msgs/msg/Odometry"),
        "tf_message": tf_msg(("odom", "base_link", 5, (1.0, 2.0, 0.0), ID4)),
        "occupancy_grid": gridmaps.encode_occupancy_grid(marker_map()),
        "grid_map": gridmaps.encode_grid_map(marker_map()),
    }


DECODE: dict[str, Callable[[bytes], object]] = {
    "pointcloud2": convert.decode_pointcloud2, "image": convert.decode_image,
    "camera_info": convert.decode_camera_info, "odometry": convert.decode_odometry,
    "tf_message": convert.decode_tf_message, "occupancy_grid": gridmaps.decode_occupancy_grid,
    "grid_map": gridmaps.decode_grid_map}


@pytest.mark.parametrize("name", list(DECODE))
def test_mutated_payloads_raise_only_decode_error(name: str) -> None:
    """Seeded truncations, byte flips and splices of a valid payload: each decodes or raises DecodeError."""
    valid = _valid_payloads()
    raw = valid[name]
    DECODE[name](raw)  # the unmutated payload decodes
    rng = np.random.default_rng(11)
    others = [v for k, v in valid.items() if k != name]
    rejected = 0
    for i in range(150):
        b = bytearray(raw)
        if i % 3 == 0:
            b = b[:int(rng.integers(0, len(b)))]
        elif i % 3 == 1:
            for j in rng.integers(4, len(b), 1 + i % 5):
                b[j] = int(rng.integers(0, 256))
        else:
            b = b[:4] + bytearray(others[i % len(others)][4:])
        try:
            DECODE[name](bytes(b))
        except DecodeError:
            rejected += 1
    assert rejected > 50  # the mutations do reach the checks
