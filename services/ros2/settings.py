"""ROS 2 bridge settings (env ``TTA_*``, nested with ``__``, e.g. ``TTA_ROS2__STYLE=bridge``,
``TTA_ROS2__DISTRO=humble``, ``TTA_ROS2__TOPICS__LIDARS='[{"topic": "/points", "sensor": "ouster"}]'``).

Static for the life of the process. Topics are ROS names (``/velodyne_points``); ``namespace`` is put
in front of every one of them, in and out (rmw_zenoh: the node's namespace; zenoh-bridge-ros2dds: the
bridge's ``namespace`` setting, which it applies to ``/tf`` too).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from common import layers as L
from common.keys import CHUNK_PATTERN
from common.ros2.keys import topic_name
from common.settings import HttpSettings, ServiceSettings

Style = Literal["rmw_zenoh", "bridge"]
RosDistro = Literal["humble", "jazzy", "kilted"]
_FRAME = r"^[A-Za-z0-9_][A-Za-z0-9_./\-]*$"


def _topic(v: str) -> str:
    try:
        return topic_name(v)
    except ValueError as e:
        raise ValueError(str(e)) from None


class LidarTopic(BaseModel):
    """A sensor_msgs/PointCloud2 topic and the LiDAR name it becomes (``sensor/lidar/<sensor>``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    topic: str = "/velodyne_points"
    sensor: str = Field("velodyne", pattern=CHUNK_PATTERN)

    @field_validator("topic")
    @classmethod
    def _check_topic(cls, v: str) -> str:
        return _topic(v)


class CameraTopics(BaseModel):
    """One camera: its sensor_msgs/Image and CameraInfo topics (optionally a depth image registered to
    the colour image, same size and frame) and the camera name it becomes (``sensor/camera/<name>/image``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field("front", pattern=CHUNK_PATTERN)
    image: str = "/camera/image_raw"
    camera_info: str = "/camera/camera_info"
    depth: str | None = Field(None, description="32FC1 [m] or 16UC1 [mm] depth image topic, e.g. "
                              "/camera/aligned_depth_to_color/image_raw")

    @field_validator("image", "camera_info", "depth")
    @classmethod
    def _check_topics(cls, v: str | None) -> str | None:
        return None if v is None else _topic(v)


class Topics(BaseModel):
    """The ROS 2 topics read and written."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    lidars: list[LidarTopic] = Field(default_factory=lambda: [LidarTopic()])
    odom: str | None = Field("/odom", description="nav_msgs/Odometry; null: none (the base pose then only from /tf)")
    tf: str = "/tf"
    tf_static: str = "/tf_static"
    cameras: list[CameraTopics] = Field(default_factory=lambda: [CameraTopics()])
    costmap: str = Field("/tta/costmap", description="nav_msgs/OccupancyGrid out (TRANSIENT_LOCAL, depth 1)")
    grid_map: str = Field("/tta/grid_map", description="grid_map_msgs/GridMap out, all layers (TRANSIENT_LOCAL, "
                          "depth 1)")

    @field_validator("odom", "tf", "tf_static", "costmap", "grid_map")
    @classmethod
    def _check_topics(cls, v: str | None) -> str | None:
        return None if v is None else _topic(v)

    @model_validator(mode="after")
    def _distinct(self) -> Topics:
        sensors = [t.sensor for t in self.lidars]
        cameras = [c.name for c in self.cameras]
        for what, names in (("LiDAR sensor", sensors), ("camera", cameras)):
            if len(set(names)) != len(names):
                raise ValueError(f"{what} names must be distinct, got {names}")
        topics = [t.topic for t in self.lidars] + [x for c in self.cameras for x in (c.image, c.camera_info, c.depth)
                                                   if x is not None]
        topics += [x for x in (self.odom, self.tf, self.tf_static, self.costmap, self.grid_map) if x is not None]
        if len(set(topics)) != len(topics):
            raise ValueError(f"every topic must appear once, got {topics}")
        return self


class Ros2Params(BaseModel):
    """How the bridge joins the ROS 2 graph, which frames are ours, and how long it waits for TF."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    style: Style = Field("rmw_zenoh", description="rmw_zenoh keys with attachments and liveliness tokens, or "
                         "zenoh-bridge-ros2dds plain keys")
    distro: RosDistro = Field("jazzy", description="the robot's distro: key hash of what the bridge publishes "
                              "(humble: TypeHashNotSupported) and the typestore; subscriptions take any hash")
    domain_id: int = Field(0, ge=0, le=232, description="ROS_DOMAIN_ID (rmw_zenoh keys; the bridge sets its own)")
    namespace: str | None = Field(None, description="put before every topic, e.g. /robot1")
    legacy_attachment: bool = Field(False, description="string-labelled attachment of rmw_zenoh Humble 0.1.0-0.1.1 "
                                    "and Jazzy 0.2.0-0.2.3 on what the bridge publishes")
    node_name: str = Field("tta_bridge", pattern=r"^[A-Za-z_][A-Za-z0-9_]*$",
                           description="the node name in the liveliness tokens (ros2 node list)")
    odom_frame: str = Field("odom", pattern=_FRAME, description="the robot's odometry frame: our odom")
    base_frame: str = Field("base_link", pattern=_FRAME, description="the robot's base frame: our base")
    odom_to_tf: bool = Field(True, description="the Odometry topic's pose is also a TF edge odom_frame -> its "
                             "child_frame_id (off when /tf carries it and names other frames)")
    topics: Topics = Topics()
    costmap_layer: str = Field(L.T_FUSED, description="traversability layer of the OccupancyGrid: "
                               "occupancy = round(100 (1 - t)), NaN -> -1")
    grid_map_type_hash: str | None = Field(None, pattern=r"^RIHS01_[0-9a-f]{64}$",
                                           description="grid_map_msgs/GridMap's RIHS01 hash where a robot's "
                                           "build disagrees with the one computed from the .msg texts")
    tf_history_s: float = Field(10.0, gt=0.0, le=3600.0, description="dynamic TF kept per edge [s]")
    tf_tolerance_s: float = Field(0.1, ge=0.0, le=10.0, description="a stamp this far beyond an edge's TF "
                                  "history takes its end sample [s]")
    tf_wait_s: float = Field(0.5, ge=0.0, le=10.0, description="a cloud or image whose transform is not there "
                             "yet waits this long for TF before it is rejected [s]")
    depth_sync_s: float = Field(0.05, ge=0.0, le=1.0, description="a depth image pairs with the colour image "
                                "whose stamp is at most this far from its own [s]")
    max_points: int = Field(2_000_000, ge=1, description="larger PointCloud2 messages are rejected")

    @field_validator("namespace")
    @classmethod
    def _check_namespace(cls, v: str | None) -> str | None:
        if v is None or v.strip("/") == "":
            return None
        return _topic(v.rstrip("/"))


class Ros2Settings(ServiceSettings):
    """Everything the bridge process reads at start."""

    http: HttpSettings = HttpSettings(port=8083)
    ros2: Ros2Params = Ros2Params()
