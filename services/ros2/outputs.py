"""The fused map out to ROS 2: nav_msgs/OccupancyGrid and grid_map_msgs/GridMap, latched.

TRANSIENT_LOCAL depth 1 the way rmw_zenoh does it: a zenoh-ext advanced publisher with a cache of one
sample, publisher detection (a late subscriber with history finds it and fetches the cache) and a
500 ms heartbeat (the publisher is reliable). rmw_zenoh style adds the attachment to every sample
(sequence number from 1, source timestamp, GID); zenoh-bridge-ros2dds style publishes the bare CDR,
which newer bridges fetch with the same advanced-subscriber history for a TRANSIENT_LOCAL reader.
"""

from __future__ import annotations

import hashlib
import time

import zenoh
import zenoh.ext as zx

from common.errors import InvalidInput
from common.messages import GridMap
from common.ros2.gridmaps import encode_grid_map, encode_occupancy_grid
from common.ros2.keys import encode_attachment
from services.ros2.endpoints import Endpoint
from services.ros2.ingest import ODOM
from services.ros2.settings import Ros2Params

HEARTBEAT_S = 0.5


class LatchedPublisher:
    """One ROS 2 topic written with a cache of one sample; ``attach`` adds rmw_zenoh's attachment."""

    def __init__(self, session: zenoh.Session, endpoint: Endpoint, attach: bool, legacy: bool) -> None:
        self.endpoint = endpoint
        self.attach = attach
        self.legacy = legacy
        self.seq = 0
        self._session = session
        # rmw_zenoh does not check the GID; one stable per session and topic, as a ROS publisher's is.
        self.gid = hashlib.sha256(f"{session.zid()}/{endpoint.topic}".encode()).digest()[:16]
        self._pub = zx.declare_advanced_publisher(
            session, endpoint.key, cache=zx.CacheConfig(1), publisher_detection=True,
            sample_miss_detection=zx.MissDetectionConfig(heartbeat=HEARTBEAT_S, sporadic_heartbeat=None))

    def put(self, payload: bytes) -> None:
        """Publish one CDR payload (stamped, so the cache and late joiners can order samples)."""
        self.seq += 1
        attachment = encode_attachment(self.seq, time.time_ns(), self.gid, self.legacy) if self.attach else None
        self._pub.put(payload, attachment=attachment, timestamp=self._session.new_timestamp())

    def close(self) -> None:
        self._pub.undeclare()


class MapOutput:
    """Our fused GridMap -> the costmap and grid_map topics, in the robot's odometry frame."""

    def __init__(self, session: zenoh.Session, p: Ros2Params, endpoints: list[Endpoint]) -> None:
        self.p = p
        attach = p.style == "rmw_zenoh"
        self.publishers = {e.role: LatchedPublisher(session, e, attach, p.legacy_attachment) for e in endpoints}

    def publish(self, m: GridMap) -> None:
        """Encode and publish both messages of one map.

        :raises InvalidInput: kind ``layer`` when the map lacks the costmap layer, ``frame`` when it is
            not in odom.
        """
        if m.frame_id != ODOM:
            raise InvalidInput("GridMap.frame_id", f"{m.frame_id!r}; the bridge publishes maps in odom", "frame")
        if self.p.costmap_layer not in m.layers:
            raise InvalidInput("GridMap.layers", f"no {self.p.costmap_layer!r} for the costmap; it has "
                               f"{sorted(m.layers)}", "layer")
        frame, distro = self.p.odom_frame, self.p.distro
        self.publishers["costmap"].put(encode_occupancy_grid(m, self.p.costmap_layer, frame, distro))
        self.publishers["grid_map"].put(encode_grid_map(m, frame_id=frame, distro=distro))

    def close(self) -> None:
        for pub in self.publishers.values():
            pub.close()
