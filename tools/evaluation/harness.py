"""Drive the simulated vehicle through the services' own cores, in simulated time, and score the maps
against the course's ground truth.

The steps are the services' only implementations: :class:`services.mapper.core.MapBuilder`,
:class:`services.segmenter.core.FrameSegmenter` (the configured model slots and the density switch)
and :class:`services.fuser.fusion.Fusion`. They are called as the running services call them: the map
is rebuilt after every range message, fused after every new elevation map and every semantic image.
Only the transport (and so its drops) is left out, so a run is deterministic and faster than real time.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from common import layers as L
from common.geometry import GridGeometry
from common.gridmap import geometry_of
from common.messages import GridMap, Image, PointCloud, StereoPair
from common.settings import ServiceSettings, Tunables
from services.fuser.fusion import Fusion
from services.mapper.core import MapBuilder, features, stream_of
from services.mapper.settings import MapperParams
from services.segmenter.core import FrameSegmenter, load_slots
from services.segmenter.settings import SegmenterParams
from services.sim.courses import EXTENTS
from services.sim.courses import CourseName as Course
from services.sim.rig import Capture, Rig
from services.sim.settings import OdomParams, SimParams
from tools.evaluation.metrics import Accuracy, same_cells
from tools.evaluation.truth import truth_on
from tools.reference_maps import RunningMean


@dataclass(frozen=True)
class Snapshot:
    """A map as it was at ``t_s`` (kept when a drive is asked to keep them)."""

    t_s: float
    geom: GridGeometry
    layers: dict[str, NDArray[np.float32]]
    robot_xy: tuple[float, float]


@dataclass
class Run:
    """What one drive produced: the accuracy sums, the snapshots, the LiDAR points seen (odom) and the
    number of camera frames each tier of the density switch segmented."""

    accuracy: Accuracy
    reference: Accuracy = field(default_factory=Accuracy)
    """The same snapshots scored for the plain per-cell inverse-variance mean of every point."""
    snapshots: list[Snapshot] = field(default_factory=list)
    points: list[NDArray[np.float32]] = field(default_factory=list)
    tiers: Counter[str] = field(default_factory=Counter)

    def summary(self) -> dict[str, object]:
        return {**self.accuracy.summary(), "tiers": dict(sorted(self.tiers.items())),
                "reference": self.reference.summary()}


def _events(rig: Rig, sim: SimParams, duration_s: float) -> list[tuple[float, str, str]]:
    """(time [s], "lidar" | "camera", camera name) in time order, cameras staggered as the simulator does."""
    lidar_dt, cam_dt = 1.0 / sim.rate_hz, 1.0 / sim.camera_rate_hz
    cams = rig.cameras
    return sorted([(k * lidar_dt, "lidar", "") for k in range(int(duration_s / lidar_dt))]
                  + [(k * cam_dt + i * cam_dt / len(cams), "camera", c) for k in range(int(duration_s / cam_dt))
                     for i, c in enumerate(cams)])


def drive(seed: int = 0, start_s_m: float = 21.0, duration_s: float = 28.0, stereo_depth: bool = True,
          snapshot_every_s: float = 1.0, keep_points: bool = False, tunables: Tunables | None = None,
          params: MapperParams | None = None, segmenter: SegmenterParams | None = None,
          course: Course = "lanes", sensor_height_m: float | None = None, speed_mps: float | None = None,
          stereo_pairs: bool = False, camera_style: str | None = None) -> Run:
    """Drive ``duration_s`` [s] from ``start_s_m`` [m along the lap] with exact odometry; integrate every
    LiDAR scan (and, with ``stereo_depth``, every camera depth image), segment every camera image with
    the slots of ``segmenter`` (default: the segmenter service's), and score the fused map every
    ``snapshot_every_s``, on the simulator's ``course`` with the LiDAR mast at ``sensor_height_m``, driving
    at ``speed_mps`` (0: standing still; None: the simulator's default). With ``stereo_pairs`` the cameras'
    range comes from their rectified pairs through the mapper's own matcher instead of depth images.
    ``camera_style``: "photometric" or "flat" images (None: the simulator's default).
    Every snapshot is scored for the map and, on the same cells, for the plain per-cell mean of every
    point integrated (``Run.reference``)."""
    extra: dict[str, object] = {} if speed_mps is None else {"speed_mps": speed_mps}
    if camera_style is not None:
        extra["camera"] = {"style": camera_style}
    sim = SimParams(seed=seed, start_s_m=start_s_m, course=course, sensor_height_m=sensor_height_m,
                    odom=OdomParams(drift_xy_m_per_sqrt_m=0.0, drift_yaw_deg_per_sqrt_m=0.0), **extra)
    rig = Rig(sim)
    p = (params or MapperParams()).model_copy(update={"depth_inputs": stereo_depth})
    t = tunables or Tunables()
    builder = MapBuilder(p)
    x0, y0, x1, y1 = EXTENTS[course]
    margin = max(p.elevation.length_m) / 2  # the map reaches this far past the course's edge
    mean = RunningMean((x0 - margin, y0 - margin, x1 + margin, y1 + margin), p.elevation.resolution_m)
    seg = FrameSegmenter(load_slots(segmenter or SegmenterParams()), t.segmenter)
    fusion = Fusion(ServiceSettings().stale_after_s)
    run = Run(Accuracy(keep_cells=True))
    fused: GridMap | None = None
    elevation: GridMap | None = None
    next_snapshot = snapshot_every_s
    for t_s, kind, cam in _events(rig, sim, duration_s):
        cap = Capture(t_s, int(1e9) + int(t_s * 1e9))
        builder.odometry(rig.odometry(cap), t_s)
        msg: PointCloud | Image | StereoPair
        if kind == "lidar":
            msg = rig.cloud(cap)
            m = builder.measure(msg)
            if keep_points:
                run.points.append(m.points if m is not None else np.empty((0, 3), np.float32))
        else:
            img = rig.image(cam, cap)
            # the right eye is rendered only when its pair is measured
            msg = rig.stereo(cam, cap, img.rgb) if stereo_pairs and stereo_depth else img
            m = builder.measure(msg) if stereo_depth and builder.wants(msg) else None
            sem = seg.segment(img, t_s)
            run.tiers[sem.tier] += 1
            fusion.add_semantic(sem, t_s)
        done = None  # MapBuilder.add, in its two steps, so the reference gets the same points
        if m is not None and len(m.points):
            done = builder.integrate(m, stream_of(msg), msg.stamp_ns, t_s)
            mean.add(m.points, m.variance)
        if done is not None and done.changed:
            elevation = builder.snapshot(t_s)
        if elevation is not None:
            fused = fusion.fuse(elevation, t, t_s)
        if t_s >= next_snapshot and fused is not None:
            next_snapshot += snapshot_every_s
            _score(fused, rig, t, p, t_s, run, keep_points, mean)
    return run


def _score(fused: GridMap, rig: Rig, t: Tunables, p: MapperParams, t_s: float, run: Run, keep: bool,
           mean: RunningMean) -> None:
    g = geometry_of(fused)
    layers = dict(fused.layers)
    truth = truth_on(g, rig.world, t_s, t, p)
    run.accuracy.add(g, layers, truth, fused.robot_xy, rig.world.patches())
    ref = mean.elevation_on(g)
    run.reference.add(g, {L.ELEVATION: ref, **features(ref, g.resolution_m, p)}, truth, fused.robot_xy,
                      rig.world.patches())
    if keep:
        run.snapshots.append(Snapshot(t_s, g, layers, fused.robot_xy))


def evaluate(seed: int = 0, duration_s: float = 28.0, start_s_m: float = 21.0,
             segmenter: SegmenterParams | None = None, course: Course = "lanes",
             static_s: float = 0.0, pairs: bool = False, sensor_height_m: float | None = None,
             camera_style: str | None = None) -> dict[str, object]:
    """LiDAR-only and LiDAR + stereo depth runs over the same drive (and, with ``pairs``, LiDAR + the
    cameras' rectified pairs through the mapper's matcher), and (``static_s`` > 0) the same standing still
    at its start for ``static_s``; their summaries side by side, each with its plain-mean reference, and
    (``same_cells``) each camera run against the LiDAR alone on the cells both know near the robot.
    ``sensor_height_m``: the LiDAR mast's height (None: the simulator's 0.8 m); ``camera_style`` as in
    :func:`drive`."""
    out: dict[str, object] = {"seed": seed, "duration_s": duration_s, "start_s_m": start_s_m, "course": course,
                              "static_duration_s": static_s, "sensor_height_m": sensor_height_m,
                              "camera_style": camera_style}
    runs: list[tuple[str, bool, bool, float, float | None]] = [("lidar", False, False, duration_s, None),
                                                               ("lidar_stereo", True, False, duration_s, None)]
    if pairs:
        runs += [("lidar_pairs", True, True, duration_s, None)]
    if static_s > 0:
        runs += [("lidar_static", False, False, static_s, 0.0), ("lidar_stereo_static", True, False, static_s, 0.0)]
        if pairs:
            runs += [("lidar_pairs_static", True, True, static_s, 0.0)]
    done: dict[str, Run] = {}
    for name, stereo, from_pairs, seconds, speed in runs:
        t0 = time.perf_counter()
        done[name] = drive(seed, start_s_m, seconds, stereo_depth=stereo, segmenter=segmenter, course=course,
                           speed_mps=speed, stereo_pairs=from_pairs, sensor_height_m=sensor_height_m,
                           camera_style=camera_style)
        out[name] = done[name].summary()
        out[name + "_wall_s"] = round(time.perf_counter() - t0, 1)
    # each camera run against the LiDAR-alone run of the same drive (moving or standing)
    out["same_cells"] = {name: same_cells(done["lidar_static" if speed == 0.0 else "lidar"].accuracy,
                                          done[name].accuracy)
                         for name, stereo, _, _, speed in runs if stereo}
    return out
