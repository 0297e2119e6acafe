"""The mapper: range data (LiDAR clouds, depth images) -> robot-centric elevation map + features."""

from __future__ import annotations

import logging
import time

import numpy as np
import zenoh
from numpy.typing import NDArray

from common import keys
from common.errors import InvalidInput, TerrainError
from common.geometry import GridGeometry, check_rigid, transform_points
from common.kernels.features import compute_features
from common.kernels.projection import depth_to_points
from common.messages import GridMap, Image, Odometry, PointCloud, decode
from common.transport import LatestInbox, publisher, queryable
from services.mapper.grid import HeightGrid
from services.mapper.settings import MapperParams, MapperSettings
from services.mapserve import LatestMap
from services.runtime import Service, Status

log = logging.getLogger(__name__)


def cloud_points(msg: PointCloud, p: MapperParams) -> NDArray[np.float32]:
    """The cloud's points in odom after the input checks; raises InvalidInput."""
    pts = msg.points
    if len(pts) == 0:
        raise InvalidInput("points", "empty cloud", "empty")
    if len(pts) > p.max_points:
        raise InvalidInput("points", f"{len(pts)} points, limit {p.max_points}", "too_large")
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        if p.nonfinite_points == "reject":
            raise InvalidInput("points", f"{int((~finite).sum())} non-finite points", "nonfinite")
        pts = pts[finite]
    T = check_rigid(msg.T_odom_sensor, "T_odom_sensor")
    return transform_points(T, pts)


def depth_points(msg: Image, p: MapperParams) -> NDArray[np.float32]:
    """Points in odom from an image's depth channel (empty if it has none)."""
    if msg.depth is None:
        return np.empty((0, 3), np.float32)
    T = check_rigid(msg.T_odom_camera, "T_odom_camera")
    cam = depth_to_points(msg.depth, msg.K, stride=p.depth_stride, max_range_m=p.depth_max_range_m)
    return transform_points(T, cam)


class Mapper(Service):
    """Integrates every range stream into one moving grid and publishes ``map/elevation``."""

    name = "mapper"

    def __init__(self, session: zenoh.Session, settings: MapperSettings) -> None:
        super().__init__(session, settings)
        self.params = settings.mapper
        geom = GridGeometry.centered((0.0, 0.0), self.params.length_m, self.params.resolution_m)
        self.grid = HeightGrid(geom, self.params.range_sigma_m)
        self.robot_xy = (0.0, 0.0)
        self.seq = 0
        self.source_bits: dict[str, int] = {}
        self.latest = LatestMap()
        r = self.robot
        self.odom_in = LatestInbox(session, keys.odom(r), self.wake)
        self.lidar_in = LatestInbox(session, keys.all_lidars(r), self.wake)
        self.image_in = LatestInbox(session, keys.all_camera_images(r), self.wake)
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
        for item in self.lidar_in.take():
            changed += self._on_range(item.key, item.payload, "lidar")
        for item in self.image_in.take():
            changed += self._on_range(item.key, item.payload, "depth")
        self.counters.set("dropped", self.lidar_in.dropped + self.image_in.dropped)
        if changed:
            self.publish()

    def _on_odom(self, key: str, payload: bytes) -> None:
        self.counters.inc("received")
        try:
            T = check_rigid(decode(payload, Odometry).T_odom_base, "T_odom_base")
        except TerrainError as e:
            self.reject(key, e)
            return
        self.streams.seen("odom")
        self.robot_xy = (float(T[0, 3]), float(T[1, 3]))
        if self.grid.recenter(self.robot_xy):
            self.counters.inc("recentred")

    def _on_range(self, key: str, payload: bytes, kind: str) -> int:
        self.counters.inc("received")
        try:
            if kind == "lidar":
                msg_c = decode(payload, PointCloud)
                pts, stream = cloud_points(msg_c, self.params), f"lidar/{msg_c.sensor}"
            else:
                msg_i = decode(payload, Image)
                pts, stream = depth_points(msg_i, self.params), f"depth/{msg_i.camera}"
        except TerrainError as e:
            self.reject(key, e)
            return 0
        if len(pts) == 0:
            self.counters.inc("empty_depth")
            return 0
        self.streams.seen(stream)
        self.counters.inc("points", len(pts))
        return self.grid.integrate(pts, self._bit(stream), time.monotonic())

    def build_map(self) -> GridMap:
        base = self.grid.layers(time.monotonic())
        feats = compute_features(base["elevation"], self.grid.geom.resolution_m,
                                 step_radius_cells=self.params.step_radius_cells,
                                 roughness_radius_cells=self.params.roughness_radius_cells)
        g = self.grid.geom
        self.seq += 1
        return GridMap(stamp_ns=time.time_ns(), frame_id=g.frame_id, resolution=g.resolution_m,
                       origin=g.origin_xy_m, shape=g.shape, robot_xy=self.robot_xy, seq=self.seq,
                       layers={**base, **feats})

    def publish(self) -> None:
        payload = self.latest.set(self.build_map())
        self.map_pub.put(payload)
        self.counters.inc("published")

    def status(self) -> tuple[Status, str]:
        ranges = [n for n in self.streams.names() if n.startswith(("lidar/", "depth/"))]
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
        for inbox in (self.odom_in, self.lidar_in, self.image_in):
            inbox.close()
        self.map_q.undeclare()
        self.map_pub.undeclare()
