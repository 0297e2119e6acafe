"""The simulator's publishing loop: LiDAR scans, camera images (with depth), optional stereo pairs and
odometry of the vehicle driving :mod:`services.sim.course`, in real time.

Streams (DESIGN.md section 4): ``odom`` and ``sensor/lidar/<lidar.name>`` at ``rate_hz``;
``sensor/camera/<name>/image`` for every camera at ``camera_rate_hz``, the cameras staggered evenly over
one period; ``sensor/camera/<name>/stereo`` likewise when ``camera.stereo`` is on. Each stream keeps a
fixed grid of deadlines on the monotonic clock and skips ticks it overran instead of bursting. A frame
is the world at its tick's instant ``t`` [s since start]: its ``stamp_ns`` is the wall clock of that
instant (start + ``t``), the capture time the loop starts the frame at, so messages of the same tick
(odometry and LiDAR) carry the same stamp, and the same seed gives the same data for the same ``t``.
Faults (``drop``) silence a stream for a window of ``t``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from common import keys
from common.messages import Message, encode
from common.transport import publisher
from services.sim.rig import Capture, Rig
from services.sim.settings import SimParams, SimSettings

__all__ = ["Rig", "SimParams", "SimSettings", "Ticker", "run"]

log = logging.getLogger(__name__)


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


@dataclass
class Job:
    """One paced job: at each tick, ``produce(capture)`` publishes its streams."""

    name: str
    ticker: Ticker
    produce: Callable[[Capture], None]


class Publishers:
    """Every publisher the simulator declares, by stream name; ``put`` skips streams under a fault."""

    def __init__(self, session: zenoh.Session, settings: SimSettings) -> None:
        p, robot = settings.sim, settings.robot
        self.faults = p.faults()
        self.pubs: dict[str, zenoh.Publisher] = {
            "odom": publisher(session, keys.odom(robot)),
            "lidar": publisher(session, keys.lidar(robot, p.lidar.name)),
        }
        for cam in p.camera.names:
            self.pubs[f"camera_{cam}"] = publisher(session, keys.camera_image(robot, cam))
            if p.camera.stereo:
                self.pubs[f"stereo_{cam}"] = publisher(session, keys.camera_stereo(robot, cam))
        self.counts: dict[str, int] = {}

    def wanted(self, stream: str, t_s: float) -> bool:
        """False (and counted as ``dropped``) while a fault silences ``stream``."""
        if self.faults.active(stream, t_s):
            self._count(f"dropped.{stream}")
            return False
        return True

    def put(self, stream: str, msg: Message) -> None:
        self.pubs[stream].put(encode(msg))
        self._count(f"published.{stream}")

    def _count(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1

    def close(self) -> None:
        for pub in self.pubs.values():
            pub.undeclare()


def _jobs(rig: Rig, pubs: Publishers, p: SimParams, t0: float) -> list[Job]:
    def fast(c: Capture) -> None:
        if pubs.wanted("odom", c.t_s):
            pubs.put("odom", rig.odometry(c))
        if pubs.wanted("lidar", c.t_s):
            pubs.put("lidar", rig.cloud(c))

    def camera(cam: str) -> Callable[[Capture], None]:
        def produce(c: Capture) -> None:
            left = None
            if pubs.wanted(f"camera_{cam}", c.t_s):
                msg = rig.image(cam, c)
                pubs.put(f"camera_{cam}", msg)
                left = msg.rgb
            if p.camera.stereo and pubs.wanted(f"stereo_{cam}", c.t_s):
                pubs.put(f"stereo_{cam}", rig.stereo(cam, c, left))
        return produce

    jobs = [Job("lidar", Ticker(1.0 / p.rate_hz, t0), fast)]
    period = 1.0 / p.camera_rate_hz
    n = len(p.camera.names)
    for i, cam in enumerate(p.camera.names):
        jobs.append(Job(f"camera_{cam}", Ticker(period, t0 + i * period / n), camera(cam)))
    return jobs


def run(session: zenoh.Session, settings: SimSettings, stop: threading.Event, rig: Rig | None = None) -> dict[str, int]:
    """Publish the simulated streams on ``session`` until ``stop`` is set.

    :returns: counters ``published.<stream>``, ``dropped.<stream>`` (faults) and ``skipped.<job>``
        (ticks missed by overruns).
    """
    p = settings.sim
    rig = rig if rig is not None else Rig(p)
    pubs = Publishers(session, settings)
    t0, wall0_ns = time.monotonic(), time.time_ns()
    jobs = _jobs(rig, pubs, p, t0)
    log.info("sim publishing for robot %r: odom + lidar %r at %.3g Hz, cameras %s at %.3g Hz each (%dx%d)%s, "
             "seed %d, faults %s", settings.robot, p.lidar.name, p.rate_hz, p.camera.names, p.camera_rate_hz,
             p.camera.width_px, p.camera.height_px, " + stereo" if p.camera.stereo else "", p.seed, p.drop or "none")
    log.info("sim time 0 s = stamp %d ns", wall0_ns)
    try:
        while not stop.is_set():
            for job in jobs:
                if job.ticker.due(time.monotonic()):
                    t_s = job.ticker.next_s - t0
                    job.produce(Capture(t_s, wall0_ns + int(round(t_s * 1e9))))
                    _note_skips(job.name, job.ticker.advance(time.monotonic()), job.ticker.skipped)
            stop.wait(max(0.0, min(j.ticker.next_s for j in jobs) - time.monotonic()))
    finally:
        pubs.close()
    counts = dict(pubs.counts)
    counts.update({f"skipped.{j.name}": j.ticker.skipped for j in jobs})
    log.info("sim stopped: %s", counts)
    return counts


def _note_skips(stream: str, skipped: int, total: int) -> None:
    if skipped and (total == skipped or total // 100 != (total - skipped) // 100):
        log.warning("sim %s overran its period: skipped %d tick(s), %d so far", stream, skipped, total)
