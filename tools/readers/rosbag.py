"""ROS bags (ROS 1 ``.bag``; ROS 2 ``.db3``, ``.mcap`` or a rosbag2 folder) with sensor_msgs/PointCloud2.

Read with the ``rosbags`` package (no ROS needed). Every PointCloud2 message on every topic becomes
one Scan: x, y, z (and ``intensity`` when present) are decoded from the message's ``fields`` offsets
and datatypes, ``point_step`` and ``row_step`` (any layout, either byte order), frame and stamp from
its header. The bag's TF is not applied: ``T_odom_sensor`` is the identity, so the points stay in
the message's ``frame_id``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from common.errors import ConfigError, DecodeError, InvalidInput
from common.ros2.pointcloud2 import DATATYPES, pointcloud2_fields
from tools.readers.scan import Scan, finite_rows

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
__all__ = ["DATATYPES", "POINTCLOUD2", "pointcloud2_fields", "read_bag", "scan_from_pointcloud2"]


def scan_from_pointcloud2(msg: Any, topic: str) -> Scan:
    """A Scan from a deserialised sensor_msgs/PointCloud2 (frame and stamp from its header).

    :raises InvalidInput: on a layout :func:`common.ros2.pointcloud2.pointcloud2_fields` rejects.
    """
    names = ["x", "y", "z"] + (["intensity"] if any(f.name == "intensity" for f in msg.fields) else [])
    try:
        cols = pointcloud2_fields(msg.fields, msg.point_step, msg.row_step, msg.height, msg.width,
                                  bool(msg.is_bigendian), msg.data, names)
    except DecodeError as e:
        raise InvalidInput("PointCloud2", str(e), e.kind) from e
    pts = np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(np.float32)
    keep = finite_rows(pts)
    stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    intensity = cols["intensity"][keep].astype(np.float32) if "intensity" in cols else None
    return Scan(pts[keep], np.eye(4), "lidar", stamp, topic, msg.header.frame_id or topic, intensity)


def read_bag(path: Path) -> Iterator[Scan]:
    """Every PointCloud2 message of a bag, in time order across topics.

    :raises ConfigError: if ``rosbags`` is not installed.
    :raises InvalidInput: on a file rosbags cannot open or a bag without PointCloud2 messages.
    """
    try:
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.typesys import Stores, get_typestore
    except ImportError as e:
        raise ConfigError(f"{path}: reading ROS bags needs rosbags (pip install 'tta[io]')") from e
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except (AnyReaderError, ValueError) as e:
        raise InvalidInput(str(path), f"rosbags cannot open it ({e})", "format") from e
    try:
        conns = [c for c in reader.connections if c.msgtype == POINTCLOUD2]
        if not conns:
            topics = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
            raise InvalidInput(str(path), f"no {POINTCLOUD2} topic; the bag has {topics}", "empty")
        for conn, _t, raw in reader.messages(connections=conns):
            try:
                yield scan_from_pointcloud2(reader.deserialize(raw, conn.msgtype), conn.topic)
            except InvalidInput as e:
                raise InvalidInput(f"{path} topic {conn.topic}", str(e), e.kind) from e
    finally:
        reader.close()
