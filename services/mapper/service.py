"""The mapper: every range stream (LiDAR clouds, depth images, stereo pairs) -> one probabilistic
robot-centric elevation map with geometric features, published on ``map/elevation``."""

from __future__ import annotations

import logging
import time
from functools import partial

import zenoh

from common import keys
from common.messages import Image, Odometry, PointCloud, StereoPair, decode
from common.transport import LatestInbox, Received, publisher, queryable
from services.mapper.core import MapBuilder, RangeMessage, stream_of
from services.mapper.settings import MapperSettings
from services.mapserve import LatestMap
from services.runtime import Service, Status, check_name, check_size

log = logging.getLogger(__name__)


class Mapper(Service):
    """Feeds every range stream to one :class:`MapBuilder` and publishes the map after each update."""

    name = "mapper"

    def __init__(self, session: zenoh.Session, settings: MapperSettings) -> None:
        super().__init__(session, settings)
        self.params = settings.mapper
        self.builder = MapBuilder(self.params)
        self.latest = LatestMap()
        r = self.robot
        self.odom_in = LatestInbox(session, keys.odom(r), self.wake)
        self.lidar_in = LatestInbox(session, keys.all_lidars(r), self.wake)
        self.image_in = LatestInbox(session, keys.all_camera_images(r), self.wake)
        self.stereo_in = LatestInbox(session, keys.all_camera_stereo(r), self.wake)
        self.map_pub = publisher(session, keys.map_key(r, "elevation"))
        self.map_q = queryable(session, keys.map_key(r, "elevation"), self.latest.reply)
        self.info["sources"] = {}

    def step(self) -> None:
        for item in self.odom_in.take():
            self.handle(item, self._on_odom, None)
        changed = 0
        for inbox, kind in ((self.lidar_in, PointCloud), (self.image_in, Image), (self.stereo_in, StereoPair)):
            items = inbox.take()
            if not self.builder.wants(kind):
                continue
            for item in items:
                changed += self.handle(item, partial(self._on_range, kind=kind), 0)
        self.counters.set("dropped", self.lidar_in.dropped + self.image_in.dropped + self.stereo_in.dropped)
        if changed:
            self.publish()

    def _on_odom(self, item: Received) -> None:
        self.counters.inc("received")
        moved = self.builder.odometry(decode(item.payload, Odometry), time.monotonic())
        self.streams.seen("odom")
        if moved:
            self.counters.inc("recentred")

    def _on_range(self, item: Received, kind: type[RangeMessage]) -> int:
        self.counters.inc("received")
        t0 = time.perf_counter()
        msg = decode(item.payload, kind)
        check_size(msg, self.settings.limits)
        check_name(msg.sensor if isinstance(msg, PointCloud) else msg.camera, "sensor")
        self.streams.admit(stream_of(msg))
        done = self.builder.add(msg, time.monotonic())
        if done is None:
            self.counters.inc("empty_depth")
            return 0
        self.streams.seen(done.stream)
        self.counters.inc("points", done.points)
        self.counters.inc("cells_cleared", done.stats.cleared)
        self.info["integrate_ms"] = round((time.perf_counter() - t0) * 1e3, 2)
        self.info["sources"] = dict(self.builder.source_bits)
        return done.changed

    def forget(self, stream: str) -> None:
        self.builder.forget(stream)
        self.info["sources"] = dict(self.builder.source_bits)

    def publish(self) -> None:
        payload = self.latest.set(self.builder.snapshot(time.monotonic()))
        self.map_pub.put(payload)
        self.counters.inc("published")

    def status(self) -> tuple[Status, str]:
        ranges = [n for n in self.streams.names() if n.split("/")[0] in ("lidar", "depth", "stereo")]
        if not ranges:
            return "degraded", "no range data received yet"
        stale = [n for n in ranges if not self.streams.fresh(n)]
        if len(stale) == len(ranges):
            return "degraded", "all range sensors stale: serving the last map"
        if stale:
            return "degraded", "stale: " + ", ".join(stale)
        return "ok", ""

    def stop(self) -> None:
        super().stop()
        for inbox in (self.odom_in, self.lidar_in, self.image_in, self.stereo_in):
            inbox.close()
        self.map_q.undeclare()
        self.map_pub.undeclare()


