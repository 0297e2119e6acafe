"""The bridge's ROS 2 endpoints from its settings: for each topic its type, the key expression it is
read on (any type hash) or the key it is written on, and the rmw_zenoh liveliness tokens."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from common.ros2 import keys as rk
from common.ros2.typestore import (
    CAMERA_INFO,
    GRID_MAP,
    IMAGE,
    OCCUPANCY_GRID,
    ODOMETRY,
    POINTCLOUD2,
    TF_MESSAGE,
)
from services.ros2.settings import Ros2Params

#: What an input topic carries, for dispatch: LiDAR, odometry, TF, static TF, colour, depth, camera info.
Role = Literal["lidar", "odom", "tf", "tf_static", "image", "depth", "camera_info"]


@dataclass(frozen=True)
class Endpoint:
    """One topic: its fully qualified ROS name (namespace applied), type, Zenoh key (expression) and QoS.

    ``name`` is our side's name: the LiDAR sensor or camera it belongs to, empty for odom and TF.
    """

    role: Role | Literal["costmap", "grid_map"]
    topic: str
    ros_type: str
    key: str
    qos: rk.Qos
    name: str = ""


def full_topic(p: Ros2Params, topic: str) -> str:
    """``topic`` under the namespace: ``("/robot1", "/odom")`` -> ``/robot1/odom``."""
    return rk.topic_name(topic) if p.namespace is None else rk.topic_name(p.namespace + rk.topic_name(topic))


def input_key(p: Ros2Params, topic: str, ros_type: str) -> str:
    """The key expression a topic is read on: rmw_zenoh with ``*`` for the hash (any distro), or the
    zenoh-bridge-ros2dds key under its namespace."""
    if p.style == "bridge":
        return rk.bridge_key(topic, p.namespace)
    return rk.data_key_expr(full_topic(p, topic), ros_type, p.domain_id)


def output_key(p: Ros2Params, topic: str, ros_type: str) -> str:
    """The concrete key a topic is written on (rmw_zenoh: with the distro's hash)."""
    if p.style == "bridge":
        return rk.bridge_key(topic, p.namespace)
    return rk.data_key(full_topic(p, topic), ros_type, p.distro, p.domain_id, _hash_override(p, ros_type))


def _hash_override(p: Ros2Params, ros_type: str) -> str | None:
    if ros_type == GRID_MAP and p.grid_map_type_hash is not None and p.distro != "humble":
        return p.grid_map_type_hash
    return None


def inputs(p: Ros2Params) -> list[Endpoint]:
    """Every input topic of the settings, in a stable order."""
    t = p.topics

    def ep(role: Role, topic: str, ros_type: str, qos: rk.Qos, name: str = "") -> Endpoint:
        return Endpoint(role, full_topic(p, topic), ros_type, input_key(p, topic, ros_type), qos, name)

    out = [ep("tf_static", t.tf_static, TF_MESSAGE, rk.LATCHED), ep("tf", t.tf, TF_MESSAGE, rk.Qos(depth=100))]
    if t.odom is not None:
        out.append(ep("odom", t.odom, ODOMETRY, rk.Qos(depth=10)))
    out += [ep("lidar", lt.topic, POINTCLOUD2, rk.SENSOR, lt.sensor) for lt in t.lidars]
    for c in t.cameras:
        out += [ep("camera_info", c.camera_info, CAMERA_INFO, rk.SENSOR, c.name),
                ep("image", c.image, IMAGE, rk.SENSOR, c.name)]
        if c.depth is not None:
            out.append(ep("depth", c.depth, IMAGE, rk.SENSOR, c.name))
    return out


def outputs(p: Ros2Params) -> list[Endpoint]:
    """The two map topics, TRANSIENT_LOCAL depth 1."""
    t = p.topics
    return [Endpoint("costmap", full_topic(p, t.costmap), OCCUPANCY_GRID, output_key(p, t.costmap, OCCUPANCY_GRID),
                     rk.LATCHED),
            Endpoint("grid_map", full_topic(p, t.grid_map), GRID_MAP, output_key(p, t.grid_map, GRID_MAP), rk.LATCHED)]


def liveliness_tokens(p: Ros2Params, zid: str) -> list[str]:
    """rmw_zenoh style: the node's token, an ``MS`` token per input and an ``MP`` token per output (so
    ``ros2 topic list`` shows them and drivers that publish only to listeners start); bridge style: none."""
    if p.style == "bridge":
        return []
    ns = p.namespace or "/"
    nid = 0
    tokens = [rk.node_token(zid, nid, p.node_name, ns, domain=p.domain_id)]
    eid = nid
    groups: tuple[tuple[rk.EntityKind, list[Endpoint]], ...] = (("MS", inputs(p)), ("MP", outputs(p)))
    for kind, eps in groups:
        for e in eps:
            eid += 1
            tokens.append(rk.endpoint_token(kind, zid, nid, eid, p.node_name, e.topic, e.ros_type,
                                            e.qos, p.distro, ns, domain=p.domain_id,
                                            type_hash_override=_hash_override(p, e.ros_type)))
    return tokens
