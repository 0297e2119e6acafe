"""The mapper's one implementation of its step: measurements in, GridMap snapshots out.

:class:`MapBuilder` owns the probabilistic elevation map and everything that decides what goes into
it: odometry (the map follows the robot; it grows less certain with distance and time), the noise
model of each sensor message (:mod:`.pipeline`), ray clearing, source bits, and the feature layers
of a snapshot. It does no I/O and reads no clock: the caller passes the time. The mapper service
(:mod:`.service`) feeds it decoded messages from Zenoh; the accuracy harness, ``tta map`` and the
benchmarks feed it the same way, so their figures are those of the running code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common import layers as L
from common.elevation import ElevationMap, ScanStats
from common.geometry import check_rigid
from common.kernels.features import compute_features
from common.messages import GridMap, Image, Odometry, PointCloud, StereoPair
from services.mapper.pipeline import Measurement, from_cloud, from_image, from_stereo
from services.mapper.settings import MapperParams

F32 = NDArray[np.float32]
RangeMessage = PointCloud | Image | StereoPair

#: Source bits are 32 wide (uint32 per cell); streams past the 31st share the last bit.
MAX_SOURCE_BIT = 31


@dataclass(frozen=True)
class Integration:
    """What one range message did to the map: its stream name, stamp [ns], points used and cell counts."""

    stream: str
    stamp_ns: int
    points: int
    stats: ScanStats

    @property
    def changed(self) -> int:
        """Cells that took a measurement or were cleared."""
        return self.stats.cells + self.stats.cleared


def stream_of(msg: RangeMessage) -> str:
    """The stream name of a range message: ``lidar/<sensor>``, ``depth/<camera>``, ``stereo/<camera>``."""
    if isinstance(msg, PointCloud):
        return f"{msg.kind}/{msg.sensor}"
    if isinstance(msg, Image):
        return f"depth/{msg.camera}"
    return f"stereo/{msg.camera}"


def features(elev: F32, resolution_m: float, p: MapperParams, variance: F32 | None = None) -> dict[str, F32]:
    """The geometric feature layers of an elevation layer (slope, step, roughness); ``variance`` [m^2]
    weighs the plane fit of the slope when ``slope_radius_cells`` > 0."""
    weights_var = None if variance is None else variance + np.float32(p.slope_variance_floor_m2)
    return compute_features(elev, resolution_m, step_radius_cells=p.step_radius_cells,
                            roughness_radius_cells=p.roughness_radius_cells,
                            slope_radius_cells=p.slope_radius_cells, variance=weights_var,
                            slope_edge_aware=p.slope_edge_aware)


class MapBuilder:
    """The robot-centric elevation map of one robot, fed message by message."""

    def __init__(self, params: MapperParams, center_xy_m: tuple[float, float] = (0.0, 0.0)) -> None:
        self.params = params
        self.map = ElevationMap(params.elevation, center_xy_m)
        self.base_xyz: NDArray[np.float64] | None = None
        self.odom_cov: NDArray[np.float64] | None = None
        self.robot_xy = center_xy_m
        self.data_stamp_ns = 0  # stamp of the newest measurement in the map
        self.seq = 0
        self.source_bits: dict[str, int] = {}
        self._last_motion: tuple[NDArray[np.float64], float] | None = None

    # --- odometry -------------------------------------------------------------------------------
    def odometry(self, msg: Odometry, now_s: float) -> bool:
        """Follow the robot; True when the grid moved. :raises InvalidInput: a pose that is not rigid."""
        T = check_rigid(msg.T_odom_base, "T_odom_base")
        self._motion_update(T[:3, 3].copy(), msg.cov, now_s)
        self.robot_xy = (float(T[0, 3]), float(T[1, 3]))
        return self.map.recenter(self.robot_xy)

    def _motion_update(self, xyz: NDArray[np.float64], cov: NDArray[np.float64] | None, now_s: float) -> None:
        """Between scans the map grows less certain with the distance driven and the time passed."""
        if self._last_motion is not None:
            last_xyz, last_t = self._last_motion
            dist = float(np.linalg.norm(xyz - last_xyz))
            p = self.params
            self.map.grow_variance(p.motion_variance_m2_per_m * dist
                                   + p.time_variance_m2_per_s * max(0.0, now_s - last_t))
        self._last_motion = (xyz, now_s)
        self.base_xyz = xyz
        if cov is not None and np.all(np.isfinite(cov)):
            self.odom_cov = cov

    # --- range data -----------------------------------------------------------------------------
    def measure(self, msg: RangeMessage) -> Measurement | None:
        """The points and height variances of one message; None for an image without depth.

        :raises InvalidInput: a bad cloud (empty, too large, non-finite) or pose.
        """
        p, base, cov = self.params, self.base_xyz, self.odom_cov
        if isinstance(msg, PointCloud):
            return from_cloud(msg, p, base, cov)
        if isinstance(msg, Image):
            return from_image(msg, p, base, cov)
        return from_stereo(msg, p, base, cov)

    def wants(self, msg: RangeMessage | type[RangeMessage]) -> bool:
        """Whether messages of this type are integrated at all (camera depth is optional)."""
        kind = msg if isinstance(msg, type) else type(msg)
        return kind is not Image or self.params.depth_inputs

    def add(self, msg: RangeMessage, now_s: float) -> Integration | None:
        """Measure and integrate one message; None when it carried no usable point."""
        m = self.measure(msg)
        if m is None or len(m.points) == 0:
            return None
        return self.integrate(m, stream_of(msg), msg.stamp_ns, now_s)

    def integrate(self, m: Measurement, stream: str, stamp_ns: int, now_s: float) -> Integration:
        """Fuse one measurement; LiDAR rays clear what they passed through (when the origin is known)."""
        clear = m.kind == "lidar" and self.params.visibility and m.origin is not None
        stats = self.map.integrate(m.points, m.variance, now_s, self.source_bit(stream),
                                   m.origin if clear else None,
                                   None if m.kind == "lidar" else self.params.depth_independent_points,
                                   dense=m.kind != "lidar")
        self.data_stamp_ns = max(self.data_stamp_ns, stamp_ns)
        return Integration(stream, stamp_ns, len(m.points), stats)

    def source_bit(self, stream: str) -> int:
        """The bit of ``stream`` in the ``sources`` layer: the lowest free one at its first arrival."""
        if stream not in self.source_bits:
            used = set(self.source_bits.values())
            self.source_bits[stream] = next((b for b in range(MAX_SOURCE_BIT) if b not in used), MAX_SOURCE_BIT)
        return self.source_bits[stream]

    def forget(self, stream: str) -> None:
        """Release the source bit of a stream that has gone (a later stream may take it)."""
        self.source_bits.pop(stream, None)

    # --- output ---------------------------------------------------------------------------------
    def layers(self, now_s: float) -> dict[str, F32]:
        """Base layers and feature layers of the map as it is now."""
        base = self.map.layers(now_s)
        return {**base, **features(base[L.ELEVATION], self.map.geom.resolution_m, self.params, base[L.VARIANCE])}

    def snapshot(self, now_s: float) -> GridMap:
        """The map as a GridMap message (next ``seq``, stamped with the newest measurement)."""
        g = self.map.geom
        self.seq += 1
        return GridMap(stamp_ns=self.data_stamp_ns, frame_id=g.frame_id, resolution=g.resolution_m,
                       origin=g.origin_xy_m, shape=g.shape, robot_xy=self.robot_xy, seq=self.seq,
                       layers=self.layers(now_s))
