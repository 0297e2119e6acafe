"""``tta bench ros2``: a PointCloud2 of the real VLP-16 revolution (~29k points, the velodyne driver's
22-byte layout) in as ROS 2 CDR, our PointCloud out through the bridge's conversion: Ingest's decode,
the TF placement (static base_link -> velodyne, odometry interpolated at the stamp) and our msgpack
encode. Side by side in the same run, a reference: our own msgpack decode of the equivalent PointCloud.
p50 and p99 of the wall time [ms] over 200 repetitions (20 with ``--quick``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from common.kernels.velodyne import decode_packets
from common.messages import PointCloud, decode, encode
from common.timing import percentile, timed_each
from tools.bench.base import Benchmark

#: The real revolution the tests use (Debian mrpt-common, tests/data/real/README.md).
VLP16 = Path(__file__).resolve().parents[2] / "tests" / "data" / "real" / "vlp16_75packets.bin"
PC2, ODOM, TF = "sensor_msgs/msg/PointCloud2", "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage"
T0 = 1_700_000_000_000_000_000


def _records() -> np.ndarray:
    """x, y, z, intensity float32, ring uint16, time float32 per point: the real scan, every firing slot of
    its 75 packets (28,800), the slots without a return NaN as the velodyne driver's organised clouds
    have them; or (without the test data) the mapper bench's synthetic VLP-16 revolution (~28,800)."""
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("ring", "<u2"), ("time", "<f4")])
    if VLP16.is_file():
        data = VLP16.read_bytes()
        r = decode_packets(data)
        n = len(r.points)
        rec = np.zeros(max(n, len(data) // 1206 * 384), dt)
        rec["x"][n:] = rec["y"][n:] = rec["z"][n:] = np.nan
        rec["x"][:n], rec["y"][:n], rec["z"][:n] = r.points.T
        rec["intensity"][:n], rec["ring"][:n], rec["time"][:n] = r.intensity, r.ring, r.time_offset_s
        return rec
    from tools.bench.mapper import vlp16_scan

    pts = vlp16_scan(np.random.default_rng(0))
    rec = np.zeros(len(pts), dt)
    rec["x"], rec["y"], rec["z"] = pts.T
    return rec


def messages(distro: str = "jazzy") -> dict[str, bytes]:
    """CDR of /tf_static, two /odom bracketing the cloud's stamp, and the PointCloud2."""
    from common.ros2.typestore import check_distro, header, serialize, typestore

    d = check_distro(distro)
    T: Any = typestore(d).types

    def hdr(stamp: int, frame: str) -> Any:
        return header(stamp, frame, d)

    tr = T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](0.2, 0.0, 0.9),
                                           rotation=T["geometry_msgs/msg/Quaternion"](0.0, 0.0, math.sin(0.15),
                                                                                      math.cos(0.15)))
    tfs = T[TF](transforms=[T["geometry_msgs/msg/TransformStamped"](header=hdr(T0, "base_link"),
                                                                     child_frame_id="velodyne", transform=tr)])

    def odom(stamp: int, x: float) -> bytes:
        pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x, 0.0, 0.0),
                                           orientation=T["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0))
        zero = T["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
        m = T[ODOM](header=hdr(stamp, "odom"), child_frame_id="base_link",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](
                        twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)))
        return serialize(m, ODOM, d)

    rec = _records()
    n = len(rec)
    fields = [T["sensor_msgs/msg/PointField"](name=nm, offset=off, datatype=dt, count=1)
              for nm, off, dt in (("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7), ("ring", 16, 4),
                                  ("time", 18, 7))]
    cloud = T[PC2](header=hdr(T0 + 50_000_000, "velodyne"), height=1, width=n, fields=fields, is_bigendian=False,
                   point_step=22, row_step=22 * n, data=rec.view(np.uint8).ravel(), is_dense=True)
    return {"tf_static": serialize(tfs, TF, d), "odom0": odom(T0, 0.0), "odom1": odom(T0 + 100_000_000, 1.0),
            "cloud": serialize(cloud, PC2, d)}


FIGURES = {
    "points_in": "points in the PointCloud2 (NaN rows included)",
    "points": "finite points out",
    "cdr_mb": "size of the PointCloud2 CDR payload [MB]",
    "cloud_in_p50_ms": "PointCloud2 CDR -> Ingest decode + TF placement + our encode: p50 [ms]",
    "cloud_in_p99_ms": "the same: p99 [ms]",
    "decode_only_p50_ms": "of which Ingest.cloud (CDR -> points): p50 [ms]",
    "reference_msgpack_decode_p50_ms": "reference: our msgpack decode of the equivalent PointCloud: p50 [ms]",
    "reference_msgpack_decode_p99_ms": "reference: the same: p99 [ms]",
}
TARGETS = {"cloud_in_p50_ms": 5.0}


def run(quick: bool = False) -> dict[str, float]:
    from services.ros2.ingest import Ingest  # rosbags (the ros2 extra) only when this benchmark runs
    from services.ros2.settings import Ros2Params

    n = 20 if quick else 200
    m = messages()
    ing = Ingest(Ros2Params())
    ing.tf_message(m["tf_static"], static=True)
    ing.odometry(m["odom0"])
    ing.odometry(m["odom1"])
    raw = m["cloud"]

    def convert(_: int) -> bytes:
        return encode(ing.point_cloud(ing.cloud(raw), "velodyne", strict=True))

    wire = convert(0)
    pc = decode(wire, PointCloud)
    for _ in range(3):  # warm-up (typestore caches, allocator)
        convert(0)
        decode(wire, PointCloud)
    wall, _cpu = timed_each(convert, n)
    dec, _ = timed_each(lambda i: ing.cloud(raw), n)
    ref, _ = timed_each(lambda i: decode(wire, PointCloud), n)
    from common.ros2.typestore import deserialize

    return {"points_in": float(deserialize(raw, PC2).width), "points": float(len(pc.points)), "cdr_mb": len(raw) / 1e6,
            "cloud_in_p50_ms": percentile(wall, 50), "cloud_in_p99_ms": percentile(wall, 99),
            "decode_only_p50_ms": percentile(dec, 50),
            "reference_msgpack_decode_p50_ms": percentile(ref, 50),
            "reference_msgpack_decode_p99_ms": percentile(ref, 99)}


BENCHMARK = Benchmark("ros2", "ROS 2 bridge: PointCloud2 CDR in -> our PointCloud out, against our msgpack decode",
                      FIGURES, TARGETS, run)
