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

from collections.abc import Callable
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
from common import layers as L
from common.foxglove import convert as fx
from common.messages import GridMap, Health, Image, Message, Odometry, PointCloud, SemanticImage

TF_TOPIC = "/tf"
HEALTH_TOPIC = "/tta/health"
#: The map layers a Foxglove Grid carries by default, in the live bridge and in recordings: the three
#: scores, the height and the class (17 bytes a cell of the 65 of all; every layer stays in a
#: recording's raw channel).
DISPLAY_LAYERS: tuple[str, ...] = (L.T_FUSED, L.T_GEOMETRIC, L.T_APPEARANCE, L.ELEVATION, L.CLASS_ID)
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
    :param resend_s: a sensor's unchanged extrinsic and a service's unchanged health line are sent again
        once the last one sent is this much older (by message stamps), for clients that join later
        (None: only on change).
    """

    max_points: int | None = 20_000
    jpeg_quality: int = 80
    layers: tuple[str, ...] | None = None
    resend_s: float | None = None
    _T_odom_base: NDArray[np.float64] | None = None
    _sent_extrinsics: dict[str, tuple[NDArray[np.float64], int]] = field(default_factory=dict)
    _health: dict[str, tuple[tuple[Any, ...], int]] = field(default_factory=dict)

    def add(self, key: str, msg: Message, wanted: Callable[[str], bool] | None = None) -> list[tuple[str, Proto]]:
        """Foxglove ``(topic, message)`` pairs for one of our messages (none for what has no view).

        :param wanted: topics someone listens to (None: all); a message for another topic is not
            converted at all, and what is only sent on change (extrinsics, health lines) is not marked sent.
        """
        def want(topic: str) -> bool:
            return wanted is None or wanted(topic)

        if isinstance(msg, Odometry):
            self._T_odom_base = np.asarray(msg.T_odom_base, np.float64)
            if not want(TF_TOPIC):
                return []
            return [(TF_TOPIC, fx.frame_transforms([fx.frame_transform(msg.frame_id or "odom", BASE_FRAME,
                                                                        msg.T_odom_base, msg.stamp_ns)]))]
        if isinstance(msg, Health):
            return self._health_line(msg) if want(HEALTH_TOPIC) else []
        if not isinstance(msg, GridMap | PointCloud | Image | SemanticImage):
            return []
        topic = topic_of(key)
        out: list[tuple[str, Proto]] = []
        if isinstance(msg, PointCloud | Image) and want(TF_TOPIC):
            pose = msg.T_odom_sensor if isinstance(msg, PointCloud) else msg.T_odom_camera
            out += self._extrinsic(msg.frame_id, pose, msg.stamp_ns)
        if not want(topic):
            return out
        if isinstance(msg, GridMap):
            names = None if self.layers is None else [n for n in self.layers if n in msg.layers]
            out.append((topic, fx.grid(msg, names)))
        elif isinstance(msg, PointCloud):
            out.append((topic, fx.point_cloud(msg, self.max_points)))
        elif isinstance(msg, Image):
            out.append((topic, fx.camera_image(msg, self.jpeg_quality)))
        else:
            out.append((topic, fx.semantic_image(msg)))
        return out

    def _due(self, last_stamp_ns: int, stamp_ns: int) -> bool:
        return self.resend_s is not None and stamp_ns - last_stamp_ns >= self.resend_s * 1e9

    def _health_line(self, msg: Health) -> list[tuple[str, Proto]]:
        state = (msg.status, msg.detail, tuple(sorted((n, s.get("state")) for n, s in msg.sensors.items())))
        last = self._health.get(msg.service)
        if last is not None and last[0] == state and not self._due(last[1], msg.stamp_ns):
            return []
        self._health[msg.service] = (state, msg.stamp_ns)
        return [(HEALTH_TOPIC, fx.health_log(msg))]

    def _extrinsic(self, frame: str, T_odom_sensor: NDArray[np.float64], stamp_ns: int) -> list[tuple[str, Proto]]:
        if self._T_odom_base is None or not frame or frame in ("odom", BASE_FRAME):
            return []
        T = fx.relative(self._T_odom_base, T_odom_sensor)
        sent = self._sent_extrinsics.get(frame)
        if sent is not None and not self._due(sent[1], stamp_ns):
            last = sent[0]
            if np.abs(T[:3, 3] - last[:3, 3]).max() <= TF_CHANGE_M \
                    and np.abs(T[:3, :3] - last[:3, :3]).max() <= TF_CHANGE_RAD:
                return []
        self._sent_extrinsics[frame] = (T, stamp_ns)
        return [(TF_TOPIC, fx.frame_transforms([fx.frame_transform(BASE_FRAME, frame, T, stamp_ns)]))]


def main_topic(key: str, msg: Message) -> str | None:
    """The topic :meth:`View.add` sends ``msg``'s own conversion on (None: it has none; odometry: ``/tf``)."""
    if isinstance(msg, Odometry):
        return TF_TOPIC
    if isinstance(msg, Health):
        return HEALTH_TOPIC
    if isinstance(msg, GridMap | PointCloud | Image | SemanticImage):
        return topic_of(key)
    return None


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
