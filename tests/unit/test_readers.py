"""Recorded-data readers (tools/readers/): every format on real points.

Fixtures in tests/data/real/ (sources in its README): the real VLP-16 revolution as raw packets, as a
pcap from our writer and as PCD files written by PCL 1.13 (binary, binary_compressed), and the laspy
LAS 1.4 tile. ASCII PCD, PLY, NPY/NPZ, LAZ and the ROS bags are written here from the same real points.
"""

from __future__ import annotations

import importlib
import os
import struct
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from common.errors import ConfigError, InvalidInput
from common.kernels import velodyne
from tools.readers import Scan, read_scans
from tools.readers.pcap import write_pcap
from tools.readers.pcd import lzf_decompress

REAL = Path(__file__).resolve().parents[1] / "data" / "real"
PACKETS = REAL / "vlp16_75packets.bin"
TILE = REAL / "file_with_both_wkt_and_geotiff_vlrs.las"
FT_US = 1200.0 / 3937.0


@pytest.fixture(scope="module")
def scan() -> velodyne.VelodyneReturns:
    return velodyne.decode_packets(PACKETS.read_bytes())


def optional(module: str) -> ModuleType:
    """An optional reader dependency (the io and test extras): skip without it, but fail in CI."""
    try:
        return importlib.import_module(module)
    except ImportError:
        if os.environ.get("CI"):
            pytest.fail(f"{module} is missing in CI: the test extra must install it")
        pytest.skip(f"{module} is not installed (pip install 'tta[io]')")
        raise


def one(path: Path) -> Scan:
    scans = list(read_scans(path))
    assert len(scans) == 1
    return scans[0]


# --- npy / npz --------------------------------------------------------------------------------------


def test_npy_takes_the_first_three_columns_and_drops_nan_rows(tmp_path: Path,
                                                              scan: velodyne.VelodyneReturns) -> None:
    table = np.column_stack([scan.points, scan.intensity]).astype(np.float64)
    table[5, 1] = np.nan
    np.save(tmp_path / "cloud.npy", table)
    s = one(tmp_path / "cloud.npy")
    assert s.points.shape == (len(table) - 1, 3) and s.points.dtype == np.float32
    np.testing.assert_array_equal(s.points, np.delete(scan.points, 5, axis=0))
    np.testing.assert_array_equal(s.T_odom_sensor, np.eye(4))
    assert (s.kind, s.stamp_ns, s.sensor) == ("lidar", 0, "cloud")


def test_npz_uses_points_pose_stamp_and_intensity(tmp_path: Path, scan: velodyne.VelodyneReturns) -> None:
    T = np.eye(4)
    T[:3, 3] = (1.0, 2.0, 0.5)
    np.savez(tmp_path / "s.npz", other=np.zeros(3), points=scan.points, T_odom_sensor=T, stamp_ns=np.int64(42),
             intensity=scan.intensity)
    s = one(tmp_path / "s.npz")
    np.testing.assert_array_equal(s.points, scan.points)
    np.testing.assert_array_equal(s.T_odom_sensor, T)
    assert s.stamp_ns == 42 and s.intensity is not None and s.intensity[0] == scan.intensity[0]
    np.savez(tmp_path / "first.npz", scan.points)
    assert len(one(tmp_path / "first.npz").points) == len(scan.points)


def test_npz_with_a_non_rigid_pose_is_rejected_naming_the_file(tmp_path: Path) -> None:
    np.savez(tmp_path / "bad.npz", points=np.ones((4, 3)), T_odom_sensor=2 * np.eye(4))
    with pytest.raises(InvalidInput, match="bad.npz"):
        one(tmp_path / "bad.npz")


@pytest.mark.parametrize("make", [
    lambda p: np.save(p / "x.npy", np.ones((5, 2))),
    lambda p: (p / "x.npy").write_bytes(b"not numpy"),
    lambda p: (p / "x.npz").write_bytes(b"PK not a zip"),
])
def test_bad_numpy_files_are_rejected(tmp_path: Path, make: Callable[[Path], object]) -> None:
    make(tmp_path)
    path = next(tmp_path.iterdir())
    with pytest.raises(InvalidInput, match=str(path)):
        one(path)


# --- pcd --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["vlp16_every10th_pcl_binary.pcd", "vlp16_every10th_pcl_compressed.pcd"])
def test_pcd_written_by_pcl_reads_back_the_real_points(name: str, scan: velodyne.VelodyneReturns) -> None:
    s = one(REAL / name)
    np.testing.assert_array_equal(s.points, scan.points[::10])
    assert s.intensity is not None
    np.testing.assert_array_equal(s.intensity, scan.intensity[::10])
    np.testing.assert_allclose(s.T_odom_sensor[:3, 3], [0.0, 0.0, 0.09])  # the VIEWPOINT line


def write_ascii_pcd(path: Path, points: np.ndarray, ring: np.ndarray, viewpoint: str) -> None:
    lines = ["# .PCD v0.7", "VERSION 0.7", "FIELDS ring x y z rgb_", "SIZE 2 4 4 8 1", "TYPE U F F F U",
             "COUNT 1 1 1 1 3", f"WIDTH {len(points)}", "HEIGHT 1", f"VIEWPOINT {viewpoint}",
             f"POINTS {len(points)}", "DATA ascii"]
    rows = [f"{r} {p[0]!r} {p[1]!r} {p[2]!r} 1 2 3" for r, p in zip(ring, points.tolist(), strict=True)]
    path.write_text("\n".join(lines + rows) + "\n")


def test_ascii_pcd_finds_xyz_among_other_fields_and_applies_the_viewpoint(tmp_path: Path,
                                                                          scan: velodyne.VelodyneReturns) -> None:
    pts = scan.points[:300].astype(np.float64)
    pts[7] = np.nan
    write_ascii_pcd(tmp_path / "a.pcd", pts, scan.ring[:300], "1 2 3 0.7071068 0 0 0.7071068")
    s = one(tmp_path / "a.pcd")
    np.testing.assert_array_equal(s.points, np.delete(scan.points[:300], 7, axis=0))
    np.testing.assert_allclose(s.T_odom_sensor[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(s.T_odom_sensor[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-6)  # yaw 90


def test_binary_pcd_with_padding_and_a_multi_count_field(tmp_path: Path, scan: velodyne.VelodyneReturns) -> None:
    n = 500
    rec = np.zeros(n, [("_", "u1", (4,)), ("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("normal", "<f4", (3,))])
    rec["x"], rec["y"], rec["z"] = scan.points[:n].T
    head = ("VERSION .7\nFIELDS _ x y z normal\nSIZE 1 8 8 8 4\nTYPE U F F F F\nCOUNT 4 1 1 1 3\n"
            f"WIDTH {n}\nHEIGHT 1\nPOINTS {n}\nDATA binary\n")
    (tmp_path / "b.pcd").write_bytes(head.encode() + rec.tobytes())
    np.testing.assert_array_equal(one(tmp_path / "b.pcd").points, scan.points[:n])
    (tmp_path / "short.pcd").write_bytes(head.encode() + rec.tobytes()[:-1])
    with pytest.raises(InvalidInput, match="short.pcd"):
        one(tmp_path / "short.pcd")


def test_lzf_back_references_may_overlap_their_output() -> None:
    # literal "abc", then a reference of length 7 at distance 3: "abcabca", then literal "Z".
    stream = bytes([2]) + b"abc" + bytes([(5 << 5) | 0, 2]) + bytes([0]) + b"Z"
    assert lzf_decompress(stream, 11) == b"abcabcabcaZ"
    with pytest.raises(InvalidInput, match="back reference"):
        lzf_decompress(bytes([(1 << 5), 9]), 3)
    with pytest.raises(InvalidInput, match="header says"):
        lzf_decompress(bytes([0]) + b"a", 2)


def test_pcd_without_z_or_with_unknown_data_is_rejected(tmp_path: Path) -> None:
    (tmp_path / "noz.pcd").write_text("FIELDS x y\nSIZE 4 4\nTYPE F F\nWIDTH 1\nHEIGHT 1\nDATA ascii\n1 2\n")
    with pytest.raises(InvalidInput, match=r"\['z'\]"):
        one(tmp_path / "noz.pcd")
    (tmp_path / "odd.pcd").write_text("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA zip\n")
    with pytest.raises(InvalidInput, match="zip"):
        one(tmp_path / "odd.pcd")


# --- ply --------------------------------------------------------------------------------------------


def ply_bytes(points: np.ndarray, fmt: str) -> bytes:
    n = len(points)
    head = (f"ply\nformat {fmt} 1.0\ncomment real VLP-16 points\nelement camera 1\nproperty float k\n"
            f"element vertex {n}\nproperty uchar red\nproperty double x\nproperty double y\nproperty float z\n"
            "property float intensity\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n")
    if fmt == "ascii":
        body = "0.5\n" + "".join(f"7 {p[0]!r} {p[1]!r} {float(p[2])!r} {i}\n" for p, i in
                                 zip(points.tolist(), range(n), strict=True)) + "3 0 1 2\n"
        return head.encode() + body.encode()
    order = "<" if fmt == "binary_little_endian" else ">"
    rec = np.zeros(n, [("red", "u1"), ("x", order + "f8"), ("y", order + "f8"), ("z", order + "f4"),
                       ("intensity", order + "f4")])
    rec["red"], rec["x"], rec["y"], rec["z"], rec["intensity"] = 7, points[:, 0], points[:, 1], points[:, 2], range(n)
    return head.encode() + np.array([0.5], order + "f4").tobytes() + rec.tobytes() + b"\x03" + bytes(12)


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_ply_vertex_xyz_and_intensity(tmp_path: Path, fmt: str, scan: velodyne.VelodyneReturns) -> None:
    pts = scan.points[:400]
    (tmp_path / "c.ply").write_bytes(ply_bytes(pts, fmt))
    s = one(tmp_path / "c.ply")
    np.testing.assert_array_equal(s.points, pts)
    assert s.intensity is not None and s.intensity[-1] == 399


def test_ply_errors_name_the_file(tmp_path: Path) -> None:
    (tmp_path / "nomagic.ply").write_bytes(b"plx\nend_header\n")
    (tmp_path / "noz.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                                       b"property float y\nend_header\n1 2\n")
    (tmp_path / "short.ply").write_bytes(ply_bytes(np.ones((3, 3)), "binary_little_endian")[:-20])
    for name in ("nomagic.ply", "noz.ply", "short.ply"):
        with pytest.raises(InvalidInput, match=name):
            one(tmp_path / name)


# --- las / laz --------------------------------------------------------------------------------------


def test_las_tile_is_in_metres_with_classes() -> None:
    optional("laspy")
    s = one(TILE)
    assert len(s.points) == 25408 and s.classification is not None and s.intensity is not None
    assert (s.classification == 2).sum() == 9808  # ground
    extent = np.ptp(s.points, axis=0)
    np.testing.assert_allclose(extent[:2], [60.0 * FT_US, 40.0 * FT_US], atol=0.01)  # 18.3 m x 12.2 m
    # odom = NAD83(2011) / Nebraska in metres; the points keep mm precision relative to the corner.
    corner = s.T_odom_sensor[:3, 3]
    assert 745_000 < corner[0] < 746_000 and 184_000 < corner[1] < 185_000 and 400 < corner[2] < 430
    assert not s.sensor_origin_known


def test_laz_round_trip_through_lazrs(tmp_path: Path) -> None:
    las = optional("laspy").read(TILE)
    las.write(tmp_path / "tile.laz")
    a, b = one(TILE), one(tmp_path / "tile.laz")
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.classification, b.classification)  # type: ignore[arg-type]


def test_a_broken_las_is_rejected(tmp_path: Path) -> None:
    optional("laspy")
    (tmp_path / "broken.las").write_bytes(TILE.read_bytes()[:500])
    with pytest.raises(InvalidInput, match="broken.las"):
        one(tmp_path / "broken.las")


# --- pcap -------------------------------------------------------------------------------------------


def test_pcap_fixture_is_one_revolution_of_the_real_packets(scan: velodyne.VelodyneReturns) -> None:
    s = one(REAL / "vlp16_one_revolution.pcap")
    np.testing.assert_array_equal(s.points, scan.points)
    np.testing.assert_array_equal(s.ring, scan.ring)  # type: ignore[arg-type]
    assert s.frame_id == "velodyne" and s.stamp_ns == 1_519_637_061_085_268_000  # 2018-02-26 09:24:21.085268


def test_pcap_splits_revolutions_and_ignores_other_traffic(tmp_path: Path) -> None:
    p = velodyne.as_packets(PACKETS.read_bytes())
    payloads = [bytes(row) for row in p] * 2 + [b"position packet"]
    stamps = [i * 1_327_000 for i in range(len(payloads))]
    write_pcap(tmp_path / "two.pcap", payloads, stamps)
    write_pcap(tmp_path / "other.pcap", [b"x" * 1206], [0], port=2369)
    scans = list(read_scans(tmp_path / "two.pcap"))
    assert [len(s.points) for s in scans] == [22591, 22591]
    assert scans[1].stamp_ns == 75 * 1_327_000
    with pytest.raises(InvalidInput, match="no 1206-byte UDP packets"):
        one(tmp_path / "other.pcap")


def test_pcapng_and_truncated_captures_are_rejected(tmp_path: Path) -> None:
    (tmp_path / "ng.pcap").write_bytes(struct.pack("<I", 0x0A0D0D0A) + bytes(40))
    with pytest.raises(InvalidInput, match="pcapng"):
        one(tmp_path / "ng.pcap")
    (tmp_path / "cut.pcap").write_bytes((REAL / "vlp16_one_revolution.pcap").read_bytes()[:5000])
    with pytest.raises(InvalidInput, match="truncated"):
        one(tmp_path / "cut.pcap")


# --- ROS bags ---------------------------------------------------------------------------------------


def pointcloud2(typestore: object, scan: velodyne.VelodyneReturns, stamp_s: int, ros1: bool, z_first: bool) -> object:
    """The real scan as a PointCloud2 with a 32-byte point (padding, ring uint16) and 2 rows."""
    ts = typestore.types  # type: ignore[attr-defined]
    n = len(scan.points) // 2 * 2
    offsets = {"z": 0, "x": 4, "y": 8} if z_first else {"x": 0, "y": 4, "z": 8}
    rec = np.zeros((n, 32), np.uint8)
    for k, axis in enumerate("xyz"):
        rec[:, offsets[axis]:offsets[axis] + 4] = scan.points[:n, k].astype("<f4").view(np.uint8).reshape(n, 4)
    rec[:, 16:20] = scan.intensity[:n].astype("<f4").view(np.uint8).reshape(n, 4)
    rec[:, 20:22] = scan.ring[:n].astype("<u2").view(np.uint8).reshape(n, 2)
    PF = ts["sensor_msgs/msg/PointField"]
    fields = [PF(name=a, offset=o, datatype=7, count=1) for a, o in offsets.items()]
    fields += [PF(name="intensity", offset=16, datatype=7, count=1), PF(name="ring", offset=20, datatype=4, count=1)]
    rows = rec.reshape(2, n // 2 * 32)
    data = np.concatenate([rows, np.zeros((2, 16), np.uint8)], axis=1).ravel()  # 16 bytes of row padding
    stamp = ts["builtin_interfaces/msg/Time"](sec=stamp_s, nanosec=5)
    header = (ts["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="velodyne") if ros1
              else ts["std_msgs/msg/Header"](stamp=stamp, frame_id="velodyne"))
    return ts["sensor_msgs/msg/PointCloud2"](header=header, height=2, width=n // 2, fields=fields, is_bigendian=False,
                                             point_step=32, row_step=n // 2 * 32 + 16, data=data, is_dense=True)


@pytest.fixture(scope="module")
def rosbags_modules() -> ModuleType:
    return optional("rosbags")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_rosbag2_pointcloud2_reads_by_field_offsets(tmp_path: Path, storage: str, rosbags_modules: ModuleType,
                                                   scan: velodyne.VelodyneReturns) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    bag = tmp_path / "bag"
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(bag, version=9, storage_plugin=plugin) as w:
        conn = w.add_connection("/velodyne_points", "sensor_msgs/msg/PointCloud2", typestore=store)
        other = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        w.write(other, 1, store.serialize_cdr(store.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"))
        for i, z_first in enumerate((False, True, False)):
            msg = pointcloud2(store, scan, 100 + i, False, z_first)
            w.write(conn, (100 + i) * 10**9, store.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2"))
    n = len(scan.points) // 2 * 2
    file = next(bag.glob("*.mcap" if storage == "mcap" else "*.db3"))
    for path in (bag, file):
        scans = list(read_scans(path))
        assert [s.stamp_ns for s in scans] == [100 * 10**9 + 5, 101 * 10**9 + 5, 102 * 10**9 + 5]
        for s in scans:
            np.testing.assert_array_equal(s.points, scan.points[:n])
            np.testing.assert_array_equal(s.intensity, scan.intensity[:n])  # type: ignore[arg-type]
            assert (s.frame_id, s.sensor) == ("velodyne", "/velodyne_points")


def test_ros1_bag_pointcloud2(tmp_path: Path, rosbags_modules: ModuleType, scan: velodyne.VelodyneReturns) -> None:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    with Writer(tmp_path / "v.bag") as w:
        conn = w.add_connection("/velodyne_points", "sensor_msgs/msg/PointCloud2", typestore=store)
        w.write(conn, 7 * 10**9, store.serialize_ros1(pointcloud2(store, scan, 7, True, True),
                                                       "sensor_msgs/msg/PointCloud2"))
    s = one(tmp_path / "v.bag")
    np.testing.assert_array_equal(s.points, scan.points[:len(scan.points) // 2 * 2])
    assert s.stamp_ns == 7 * 10**9 + 5


def test_a_bag_without_pointcloud2_is_rejected(tmp_path: Path, rosbags_modules: ModuleType) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(tmp_path / "b", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        w.write(c, 1, store.serialize_cdr(store.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"))
    with pytest.raises(InvalidInput, match="no sensor_msgs/msg/PointCloud2 topic"):
        one(tmp_path / "b")
    (tmp_path / "junk.mcap").write_bytes(b"\x89MCAP0\r\n garbage")
    with pytest.raises(InvalidInput, match="junk.mcap"):
        one(tmp_path / "junk.mcap")


# --- dispatch and Scan ------------------------------------------------------------------------------


def test_unknown_extensions_and_missing_paths_are_config_errors(tmp_path: Path) -> None:
    (tmp_path / "x.xyz").write_text("1 2 3\n")
    with pytest.raises(ConfigError, match="unknown point-cloud format"):
        one(tmp_path / "x.xyz")
    with pytest.raises(ConfigError, match="no such file"):
        one(tmp_path / "missing.pcd")


def test_scan_checks_its_arrays() -> None:
    with pytest.raises(InvalidInput, match="shape"):
        Scan(np.zeros((3, 2)), np.eye(4))
    with pytest.raises(InvalidInput, match="non-finite"):
        Scan(np.array([[0.0, np.inf, 0.0]]), np.eye(4))
    with pytest.raises(InvalidInput, match="intensity"):
        Scan(np.zeros((3, 3)), np.eye(4), intensity=np.zeros(2))
    s = Scan(np.zeros((3, 3), np.float64), np.eye(4, dtype=np.float32), ring=[1, 2, 3])  # type: ignore[arg-type]
    assert s.points.dtype == np.float32 and s.T_odom_sensor.dtype == np.float64 and s.ring is not None
