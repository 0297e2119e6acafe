"""The synthetic data source: publishes LiDAR scans, camera images with depth and odometry of a robot
driving a loop through :func:`services.sim.world.default_world`, in real time.

Streams (DESIGN.md section 4): ``odom`` and ``sensor/lidar/<lidar_name>`` at ``rate_hz``,
``sensor/camera/<camera_name>/image`` at ``camera_rate_hz``. Every message of one tick carries the same
capture instant: ``stamp_ns`` is the wall clock read just before the frame is generated, and the poses in
it are the trajectory's at that instant, so a consumer can pair a cloud with the odometry of equal stamp.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass

import numpy as np
import zenoh
from pydantic import BaseModel, ConfigDict, Field

from common import keys
from common.messages import Image, Message, Odometry, PointCloud, encode
from common.settings import ServiceSettings
from common.transport import publisher
from services.sim.world import (
    Trajectory,
    Vlp16,
    World,
    camera_intrinsics,
    camera_mount,
    default_world,
    lidar_mount,
    lidar_scan,
    render_camera,
)

log = logging.getLogger(__name__)

_NAME = r"^[A-Za-z0-9_\-.]+$"


class SimParams(BaseModel):
    """What the simulated robot carries and how it moves."""

    model_config = ConfigDict(extra="forbid")

    rate_hz: float = Field(10.0, gt=0.0, le=50.0, description="LiDAR scan and odometry rate [Hz]")
    camera_rate_hz: float = Field(5.0, gt=0.0, le=30.0, description="camera image rate [Hz]")
    seed: int = Field(0, ge=0, description="seed of the sensor noise")
    lidar_name: str = Field("front", pattern=_NAME)
    camera_name: str = Field("front", pattern=_NAME)
    camera_width_px: int = Field(320, ge=16, le=1920)
    camera_height_px: int = Field(240, ge=16, le=1080)
    azimuth_step_deg: float = Field(0.4, gt=0.0, le=10.0, description="LiDAR horizontal resolution [deg]")
    speed_mps: float = Field(0.3, ge=0.0, le=5.0, description="driving speed along the loop [m/s]")
    loop_radius_m: float = Field(1.5, gt=0.0, le=20.0, description="radius of the circular path [m]")


class SimSettings(ServiceSettings):
    """``python -m services.sim`` settings: ``TTA_*`` plus ``TTA_SIM__RATE_HZ=...`` etc."""

    sim: SimParams = SimParams()


@dataclass(frozen=True)
class Capture:
    """One capture instant: trajectory time [s since start] and wall-clock stamp [ns]."""

    t_s: float
    stamp_ns: int


class Rig:
    """The robot with its sensors in the world; turns a capture instant into messages.

    Each sensor draws its noise from its own generator (spawned from ``seed``), so one stream's
    content does not depend on how the other stream's frames were interleaved with it.
    """

    def __init__(self, params: SimParams, world: World | None = None) -> None:
        self.params = params
        self.world = world if world is not None else default_world()
        self.trajectory = Trajectory(radius_m=params.loop_radius_m, speed_mps=params.speed_mps)
        self.lidar = Vlp16(azimuth_step_deg=params.azimuth_step_deg)
        self.hw = (params.camera_height_px, params.camera_width_px)
        self.K = camera_intrinsics(params.camera_width_px, params.camera_height_px)
        self.T_base_lidar = lidar_mount()
        self.T_base_camera = camera_mount()
        self._rng_lidar, self._rng_camera = np.random.default_rng(params.seed).spawn(2)

    def odometry(self, c: Capture) -> Odometry:
        return Odometry(stamp_ns=c.stamp_ns, frame_id="odom", T_odom_base=self.trajectory.pose_at(c.t_s),
                        twist=self.trajectory.twist())

    def cloud(self, c: Capture) -> PointCloud:
        T = self.trajectory.pose_at(c.t_s) @ self.T_base_lidar
        points = lidar_scan(self.world, T, self.lidar, self._rng_lidar)
        name = self.params.lidar_name
        return PointCloud(stamp_ns=c.stamp_ns, frame_id=f"lidar_{name}", sensor=name, kind="lidar",
                          points=points, T_odom_sensor=T)

    def image(self, c: Capture) -> Image:
        T = self.trajectory.pose_at(c.t_s) @ self.T_base_camera
        frame = render_camera(self.world, T, self.K, self.hw, self._rng_camera)
        name = self.params.camera_name
        return Image(stamp_ns=c.stamp_ns, frame_id=f"camera_{name}", camera=name, rgb=frame.rgb, K=self.K,
                     dist=np.zeros(5), T_odom_camera=T, depth=frame.depth)


class Ticker:
    """Deadlines ``t0 + k * period`` on the monotonic clock: no drift, and after an overrun the next
    deadline is the first one still ahead (missed ticks are skipped and counted, never burst)."""

    def __init__(self, period_s: float, t0: float) -> None:
        self.period_s = period_s
        self.t0 = t0
        self.k = 0
        self.skipped = 0

    @property
    def next_s(self) -> float:
        return self.t0 + self.k * self.period_s

    def due(self, now: float) -> bool:
        return now >= self.next_s

    def advance(self, now: float) -> int:
        """Move past ``now`` (the end of the frame just produced); returns the ticks skipped."""
        k = max(self.k + 1, math.floor((now - self.t0) / self.period_s) + 1)
        skipped = k - self.k - 1
        self.k = k
        self.skipped += skipped
        return skipped


def _capture(t0: float) -> Capture:
    now = time.monotonic()
    return Capture(now - t0, time.time_ns())


def _put(pub: zenoh.Publisher, msg: Message) -> None:
    pub.put(encode(msg))


def run(session: zenoh.Session, settings: SimSettings, stop: threading.Event) -> dict[str, int]:
    """Publish the simulated streams on ``session`` until ``stop`` is set.

    :returns: counters ``published.<stream>`` and ``skipped.<stream>`` (ticks missed by overruns).
    """
    p, robot = settings.sim, settings.robot
    rig = Rig(p)
    pub_odom = publisher(session, keys.odom(robot))
    pub_lidar = publisher(session, keys.lidar(robot, p.lidar_name))
    pub_image = publisher(session, keys.camera_image(robot, p.camera_name))
    t0 = time.monotonic()
    fast, slow = Ticker(1.0 / p.rate_hz, t0), Ticker(1.0 / p.camera_rate_hz, t0)
    counts = {"published.odom": 0, "published.lidar": 0, "published.image": 0}
    log.info("sim publishing for robot %r: odom + lidar %r at %.3g Hz, camera %r at %.3g Hz (%dx%d)",
             robot, p.lidar_name, p.rate_hz, p.camera_name, p.camera_rate_hz, p.camera_width_px,
             p.camera_height_px)
    try:
        while not stop.is_set():
            if fast.due(time.monotonic()):
                c = _capture(t0)
                _put(pub_odom, rig.odometry(c))
                _put(pub_lidar, rig.cloud(c))
                counts["published.odom"] += 1
                counts["published.lidar"] += 1
                _note_skips("lidar", fast.advance(time.monotonic()), fast.skipped)
            if slow.due(time.monotonic()):
                _put(pub_image, rig.image(_capture(t0)))
                counts["published.image"] += 1
                _note_skips("camera", slow.advance(time.monotonic()), slow.skipped)
            stop.wait(max(0.0, min(fast.next_s, slow.next_s) - time.monotonic()))
    finally:
        for pub in (pub_odom, pub_lidar, pub_image):
            pub.undeclare()
    counts.update({"skipped.lidar": fast.skipped, "skipped.image": slow.skipped})
    log.info("sim stopped: %s", counts)
    return counts


def _note_skips(stream: str, skipped: int, total: int) -> None:
    if skipped and (total == skipped or total // 100 != (total - skipped) // 100):
        log.warning("sim %s overran its period: skipped %d tick(s), %d so far", stream, skipped, total)
