"""What a Foxglove client sees of the bus: our keys -> Foxglove topics and schema messages, shared by
the live bridge and the recorder so both show the same thing (docs/foxglove.md).

Topics: a key ``tta/<robot>/<rest>`` becomes ``/tta/<rest>`` (``/tta/map/fused``,
``/tta/sensor/lidar/front``, ``/tta/sensor/camera/front/image``, ``/tta/semantic/front``); odometry and
the sensors' poses become ``foxglove.FrameTransforms`` on ``/tf`` (``odom -> base`` from each
Odometry, ``base -> <sensor frame>`` from a cloud's or image's pose and the latest odometry, sent when
it changes); every service's health becomes ``foxglove.Log`` lines on ``/tta/health`` when its status,
detail or failing sensors change. Stereo pairs and the config have no Foxglove view.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud as FoxPointCloud
from google.protobuf.message import Message as Proto
from numpy.typing import NDArray

from common import keys
from common.foxglove import convert as fx
from common.messages import GridMap, Health, Image, Message, Odometry, PointCloud, SemanticImage

TF_TOPIC = "/tf"
HEALTH_TOPIC = "/tta/health"
#: Base frame of our odometry (DESIGN.md's frames: odom -> base -> sensors).
BASE_FRAME = "base"
#: A sensor's extrinsic is sent again when it moves by more than this [m] / [rad].
TF_CHANGE_M, TF_CHANGE_RAD = 1e-3, 1e-3


def topic_of(key: str) -> str:
    """``tta/<robot>/<rest>`` -> ``/tta/<rest>``.

    :raises ValueError: for a key outside ``tta/<robot>/``.
    """
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != keys.PREFIX:
        raise ValueError(f"{key!r} is not a tta/<robot>/... key")
    return "/" + "/".join([keys.PREFIX, *parts[2:]])


@dataclass
class View:
    """Stateful converter: feed it ``(key, message)`` in arrival order, send what it returns.

    :param max_points: LiDAR clouds are decimated to at most this many points (None: all).
    :param jpeg_quality: camera images as JPEG of this quality.
    :param layers: map layers to send (None: all).
    """

    max_points: int | None = 20_000
    jpeg_quality: int = 80
    layers: tuple[str, ...] | None = None
    _T_odom_base: NDArray[np.float64] | None = None
    _sent_extrinsics: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    _health: dict[str, tuple[Any, ...]] = field(default_factory=dict)

    def add(self, key: str, msg: Message) -> list[tuple[str, Proto]]:
        """Foxglove ``(topic, message)`` pairs for one of our messages (none for what has no view)."""
        if isinstance(msg, GridMap):
            names = None if self.layers is None else [n for n in self.layers if n in msg.layers]
            return [(topic_of(key), fx.grid(msg, names))]
        if isinstance(msg, Odometry):
            self._T_odom_base = np.asarray(msg.T_odom_base, np.float64)
            return [(TF_TOPIC, fx.frame_transforms([fx.frame_transform(msg.frame_id or "odom", BASE_FRAME,
                                                                        msg.T_odom_base, msg.stamp_ns)]))]
        if isinstance(msg, PointCloud):
            return [*self._extrinsic(msg.frame_id, msg.T_odom_sensor, msg.stamp_ns),
                    (topic_of(key), fx.point_cloud(msg, self.max_points))]
        if isinstance(msg, Image):
            return [*self._extrinsic(msg.frame_id, msg.T_odom_camera, msg.stamp_ns),
                    (topic_of(key), fx.camera_image(msg, self.jpeg_quality))]
        if isinstance(msg, SemanticImage):
            return [(topic_of(key), fx.semantic_image(msg))]
        if isinstance(msg, Health):
            state = (msg.status, msg.detail, tuple(sorted((n, s.get("state")) for n, s in msg.sensors.items())))
            if self._health.get(msg.service) == state:
                return []
            self._health[msg.service] = state
            return [(HEALTH_TOPIC, fx.health_log(msg))]
        return []

    def _extrinsic(self, frame: str, T_odom_sensor: NDArray[np.float64], stamp_ns: int) -> list[tuple[str, Proto]]:
        if self._T_odom_base is None or not frame or frame in ("odom", BASE_FRAME):
            return []
        T = fx.relative(self._T_odom_base, T_odom_sensor)
        last = self._sent_extrinsics.get(frame)
        if last is not None and np.abs(T[:3, 3] - last[:3, 3]).max() <= TF_CHANGE_M \
                and np.abs(T[:3, :3] - last[:3, :3]).max() <= TF_CHANGE_RAD:
            return []
        self._sent_extrinsics[frame] = T
        return [(TF_TOPIC, fx.frame_transforms([fx.frame_transform(BASE_FRAME, frame, T, stamp_ns)]))]


#: Foxglove schema of each topic kind, for declaring channels before the first message.
def schema_class(topic: str) -> type[Proto]:
    """The protobuf class sent on ``topic`` (as :meth:`View.add` makes them)."""
    if topic == TF_TOPIC:
        return FrameTransforms
    if topic == HEALTH_TOPIC:
        return Log
    if topic.startswith("/tta/map/"):
        return Grid
    if topic.startswith("/tta/sensor/lidar/"):
        return FoxPointCloud
    if topic.startswith(("/tta/sensor/camera/", "/tta/semantic/")):
        return CompressedImage
    raise ValueError(f"{topic!r} has no Foxglove schema")
