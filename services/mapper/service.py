"""The mapper: every range stream (LiDAR clouds, depth images, stereo pairs) -> one probabilistic
robot-centric elevation map with geometric features, published on ``map/elevation``."""

from __future__ import annotations

import logging
import time

import numpy as np
import zenoh
from numpy.typing import NDArray

from common import keys
from common.elevation import ElevationMap
from common.errors import TerrainError
from common.geometry import check_rigid
from common.messages import GridMap, Image, Odometry, PointCloud, StereoPair, decode
from common.transport import LatestInbox, publisher, queryable
from services.mapper.pipeline import Measurement, features, from_cloud, from_image, from_stereo
from services.mapper.settings import MapperSettings
from services.mapserve import LatestMap
from services.runtime import Service, Status

log = logging.getLogger(__name__)


class Mapper(Service):
    """Integrates every range stream into one moving map and publishes it after each update."""

    name = "mapper"

    def __init__(self, session: zenoh.Session, settings: MapperSettings) -> None:
        super().__init__(session, settings)
        self.params = settings.mapper
        self.map = ElevationMap(self.params.elevation())
        self.base_xyz: NDArray[np.float64] | None = None
        self.odom_cov: NDArray[np.float64] | None = None
        self._last_motion: tuple[NDArray[np.float64], float] | None = None
        self.robot_xy = (0.0, 0.0)
        self.data_stamp_ns = 0  # stamp of the newest measurement in the map
        self.seq = 0
        self.source_bits: dict[str, int] = {}
        self.latest = LatestMap()
        r = self.robot
        self.odom_in = LatestInbox(session, keys.odom(r), self.wake)
        self.lidar_in = LatestInbox(session, keys.all_lidars(r), self.wake)
        self.image_in = LatestInbox(session, keys.all_camera_images(r), self.wake)
        self.stereo_in = LatestInbox(session, keys.all_camera_stereo(r), self.wake)
        self.map_pub = publisher(session, keys.map_key(r, "elevation"))
        self.map_q = queryable(session, keys.map_key(r, "elevation"), self.latest.reply)
        self.info["sources"] = {}

    def _bit(self, stream: str) -> int:
        if stream not in self.source_bits:
            self.source_bits[stream] = min(len(self.source_bits), 31)
            self.info["sources"] = dict(self.source_bits)
        return self.source_bits[stream]

    def step(self) -> None:
        for item in self.odom_in.take():
            self._on_odom(item.key, item.payload)
        changed = 0
        for inbox, kind in ((self.lidar_in, "lidar"), (self.image_in, "depth"), (self.stereo_in, "stereo")):
            items = inbox.take()
            if kind == "depth" and not self.params.depth_inputs:
                continue
            for item in items:
                changed += self._on_range(item.key, item.payload, kind)
        self.counters.set("dropped", self.lidar_in.dropped + self.image_in.dropped + self.stereo_in.dropped)
        if changed:
            self.publish()

    def _on_odom(self, key: str, payload: bytes) -> None:
        self.counters.inc("received")
        try:
            msg = decode(payload, Odometry)
            T = check_rigid(msg.T_odom_base, "T_odom_base")
        except TerrainError as e:
            self.reject(key, e)
            return
        self.streams.seen("odom")
        self._motion_update(T[:3, 3].copy(), msg.cov)
        self.robot_xy = (float(T[0, 3]), float(T[1, 3]))
        if self.map.recenter(self.robot_xy):
            self.counters.inc("recentred")

    def _motion_update(self, xyz: NDArray[np.float64], cov: NDArray[np.float64] | None) -> None:
        """Between scans the map grows less certain with the distance driven and the time passed."""
        now = time.monotonic()
        if self._last_motion is not None:
            last_xyz, last_t = self._last_motion
            dist = float(np.linalg.norm(xyz - last_xyz))
            p = self.params
            self.map.grow_variance(p.motion_variance_m2_per_m * dist + p.time_variance_m2_per_s * (now - last_t))
        self._last_motion = (xyz, now)
        self.base_xyz = xyz
        if cov is not None and np.all(np.isfinite(cov)):
            self.odom_cov = cov

    def _measure(self, payload: bytes, kind: str) -> tuple[Measurement | None, str, int]:
        p, base, cov = self.params, self.base_xyz, self.odom_cov
        if kind == "lidar":
            c = decode(payload, PointCloud)
            return from_cloud(c, p, base, cov), f"{c.kind}/{c.sensor}", c.stamp_ns
        if kind == "depth":
            i = decode(payload, Image)
            return from_image(i, p, base, cov), f"depth/{i.camera}", i.stamp_ns
        s = decode(payload, StereoPair)
        return from_stereo(s, p, base, cov), f"stereo/{s.camera}", s.stamp_ns

    def _on_range(self, key: str, payload: bytes, kind: str) -> int:
        self.counters.inc("received")
        try:
            m, stream, stamp_ns = self._measure(payload, kind)
        except TerrainError as e:
            self.reject(key, e)
            return 0
        if m is None or len(m.points) == 0:
            self.counters.inc("empty_depth")
            return 0
        self.streams.seen(stream)
        self.counters.inc("points", len(m.points))
        t0 = time.perf_counter()
        clear_from = m.origin if (m.kind == "lidar" and self.params.visibility) else None
        stats = self.map.integrate(m.points, m.variance, time.monotonic(), self._bit(stream), clear_from)
        self.counters.inc("cells_cleared", stats.cleared)
        self.info["integrate_ms"] = round((time.perf_counter() - t0) * 1e3, 2)
        self.data_stamp_ns = max(self.data_stamp_ns, stamp_ns)
        return stats.cells + stats.cleared

    def build_map(self) -> GridMap:
        g = self.map.geom
        base = self.map.layers(time.monotonic())
        self.seq += 1
        return GridMap(stamp_ns=self.data_stamp_ns, frame_id=g.frame_id, resolution=g.resolution_m,
                       origin=g.origin_xy_m, shape=g.shape, robot_xy=self.robot_xy, seq=self.seq,
                       layers={**base, **features(base["elevation"], g.resolution_m, self.params)})

    def publish(self) -> None:
        payload = self.latest.set(self.build_map())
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


