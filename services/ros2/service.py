"""The ROS 2 bridge: ROS topics over rmw_zenoh or zenoh-bridge-ros2dds in, our messages out on our
keys; our fused map out as nav_msgs/OccupancyGrid and grid_map_msgs/GridMap (docs/ros2.md)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import partial

import zenoh

from common import keys
from common.errors import InvalidInput, TerrainError, TransformError
from common.messages import GridMap, Message, decode, encode
from common.ros2.convert import CloudData, ImageData
from common.ros2.keys import decode_attachment, parse_data_key
from common.transport import Received, publisher, token
from services.ros2.endpoints import Endpoint, Role, inputs, liveliness_tokens, outputs
from services.ros2.inbox import RosInbox, RosSample
from services.ros2.ingest import Ingest, convert_or_wait
from services.ros2.outputs import MapOutput
from services.ros2.settings import Ros2Settings
from services.runtime import Service, Status, check_size

#: The order inputs are taken in a step: the TF tree first, so clouds and images find their transforms.
ORDER: tuple[Role, ...] = ("tf_static", "tf", "odom", "camera_info", "depth", "lidar", "image")
MAP_STREAM = "map/fused"


@dataclass
class Waiting:
    """A decoded cloud or image whose transform was not there yet: retried after each TF update."""

    item: RosSample
    data: CloudData | ImageData
    endpoint: Endpoint
    since_s: float
    error: TransformError


class Ros2Bridge(Service):
    """One subscription per ROS input topic, one publisher per our stream, two latched ROS publishers."""

    name = "ros2"

    def __init__(self, session: zenoh.Session, settings: Ros2Settings) -> None:
        super().__init__(session, settings)
        self.p = settings.ros2
        self.ingest = Ingest(self.p)
        self.endpoints = inputs(self.p)
        self.inboxes = {e.topic: RosInbox(session, e.key, self.wake, keep_all=e.role in ("tf", "tf_static", "odom"),
                                          history=e.role == "tf_static") for e in self.endpoints}
        self.by_role: dict[str, list[Endpoint]] = {}
        for e in self.endpoints:
            self.by_role.setdefault(e.role, []).append(e)
        self.map_in = RosInbox(session, keys.map_key(self.robot, "fused"), self.wake)
        self.maps = MapOutput(session, self.p, outputs(self.p))
        self._pubs: dict[str, zenoh.Publisher] = {}
        self.waiting: dict[str, Waiting] = {}
        self.info.update({"style": self.p.style, "distro": self.p.distro, "namespace": self.p.namespace or "/"})

    def start(self) -> None:
        super().start()
        zid = str(self.session.zid())
        self._tokens = [token(self.session, k) for k in liveliness_tokens(self.p, zid)]
        self.map_in.fetch(self.session)  # the fuser's latest map, should it have published before we started

    # --- the loop -------------------------------------------------------------------------------
    def step(self) -> None:
        tf_changed = False
        for role in ORDER:
            for e in self.by_role.get(role, []):
                for item in self.inboxes[e.topic].take():
                    self.handle(item, partial(self._on_input, e), None)
                    tf_changed |= role in ("tf_static", "tf", "odom")
        if tf_changed or self.waiting:
            self._retry()
        self.counters.set("dropped", sum(i.dropped for i in self.inboxes.values()) + self.map_in.dropped)
        for m in self.map_in.take():
            self.handle(m, self._on_map, None)

    def _on_input(self, e: Endpoint, item: RosSample) -> None:
        self.counters.inc("received")
        self.counters.inc(f"received.{e.role}")
        self._check_envelope(e, item)
        ing = self.ingest
        if e.role in ("tf", "tf_static"):
            self.counters.inc("tf_transforms", ing.tf_message(item.payload, e.role == "tf_static"))
        elif e.role == "odom":
            self._publish(keys.odom(self.robot), ing.odometry(item.payload), "odom", "odometry")
        elif e.role == "camera_info":
            ing.camera_info(item.payload, e.name)
        elif e.role == "depth":
            ing.depth(item.payload, e.name)
        elif e.role == "lidar":
            self._place(item, e, ing.cloud(item.payload))
        else:
            self._place(item, e, ing.color(item.payload, e.name))

    def _check_envelope(self, e: Endpoint, item: RosSample) -> None:
        """rmw_zenoh style: a parsable key (any hash) and an attachment in either form, as rmw_zenoh's
        own subscribers require (they drop samples without one).

        :raises DecodeError: kind ``key`` or ``attachment``.
        """
        if self.p.style != "rmw_zenoh":
            return
        parse_data_key(item.key)
        if item.attachment is None:
            raise InvalidInput(e.topic, "sample without the rmw_zenoh attachment", "attachment")
        decode_attachment(item.attachment)

    # --- clouds and images, placed with TF ------------------------------------------------------
    def _place(self, item: RosSample, e: Endpoint, data: CloudData | ImageData) -> None:
        """Publish now if TF brackets the message's stamp; else wait up to ``tf_wait_s`` for it (with
        ``tf_wait_s = 0``: at once, with ``tf_tolerance_s``)."""
        wait = self.p.tf_wait_s > 0
        try:
            self._convert(e, data, strict=wait)
        except TransformError as err:
            if not wait:
                raise
            if e.topic in self.waiting:
                self.counters.inc("superseded")  # a newer message of the stream replaces the waiting one
            self.waiting[e.topic] = Waiting(item, data, e, time.monotonic(), err)

    def _convert(self, e: Endpoint, data: CloudData | ImageData, strict: bool) -> None:
        if isinstance(data, CloudData):
            cloud = self.ingest.point_cloud(data, e.name, strict)
            self._publish(keys.lidar(self.robot, e.name), cloud, f"lidar/{e.name}", "points")
            return
        image, paired = self.ingest.image(data, e.name, strict)
        check_size(image, self.settings.limits)
        if paired:
            self.counters.inc("depth_paired")
        self._publish(keys.camera_image(self.robot, e.name), image, f"camera/{e.name}", "images")

    def _retry(self) -> None:
        """Retry the waiting messages; past ``tf_wait_s`` a last try takes TF's end samples within
        ``tf_tolerance_s`` (counted as ``tf_tolerance_used``), and failing that the message is rejected."""
        now = time.monotonic()
        for topic, w in list(self.waiting.items()):
            expired = now - w.since_s >= self.p.tf_wait_s
            try:
                if convert_or_wait(partial(self._convert, w.endpoint, w.data), expired):
                    self.counters.inc("tf_tolerance_used")
            except TransformError as err:
                w.error = err
                if not expired:
                    continue
                del self.waiting[topic]
                self.reject(w.item.key, err)
            except TerrainError as err:
                del self.waiting[topic]
                self.reject(w.item.key, err)
            else:
                del self.waiting[topic]

    def _publish(self, key: str, msg: Message, stream: str, counter: str) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = publisher(self.session, key)
        pub.put(encode(msg))
        self.streams.seen(stream)
        self.counters.inc("published")
        self.counters.inc(f"published.{counter}")

    # --- the map out ----------------------------------------------------------------------------
    def _on_map(self, item: Received) -> None:
        self.counters.inc("received.map")
        m = decode(item.payload, GridMap)
        check_size(m, self.settings.limits)
        self.streams.seen(MAP_STREAM)
        self.maps.publish(m)
        self.counters.inc("published.costmap")
        self.counters.inc("published.grid_map")
        self.info["map_seq"] = m.seq

    # --- health ---------------------------------------------------------------------------------
    def status(self) -> tuple[Status, str]:
        streams = [n for n in self.streams.names() if n != MAP_STREAM]
        if not streams:
            return "degraded", "no ROS 2 input converted yet"
        stale = [n for n in streams if not self.streams.fresh(n)]
        if not self.streams.fresh(MAP_STREAM):
            stale.append(f"{MAP_STREAM} (ROS maps not updated)")
        if stale:
            return "degraded", "stale: " + ", ".join(stale)
        return "ok", ""

    def stop(self) -> None:
        super().stop()
        for t in getattr(self, "_tokens", []):
            t.undeclare()
        for inbox in self.inboxes.values():
            inbox.close()
        self.map_in.close()
        self.maps.close()
        for pub in self._pubs.values():
            pub.undeclare()

