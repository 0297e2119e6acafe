"""Drive the simulated vehicle through the system's own processing, in simulated time, and score the
maps against the course's ground truth.

The steps are those of the services: mapper pipeline and elevation map (services/mapper), segmentation
model (services/segmenter), class evidence and scores (services/fuser); only the transport is left out,
so a run is deterministic and faster than real time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from common import layers as L
from common.elevation import ElevationMap
from common.geometry import GridGeometry
from common.messages import GridMap, SemanticImage
from common.settings import Tunables
from services.evaluation.metrics import Accuracy
from services.evaluation.truth import truth_on
from services.fuser.service import Evidence, score_layers
from services.mapper.pipeline import features, from_cloud, from_image
from services.mapper.settings import MapperParams
from services.segmenter.model import SegmentationModel
from services.segmenter.settings import DEFAULT_MODEL
from services.sim.rig import Capture, Rig
from services.sim.settings import OdomParams, SimParams


@dataclass(frozen=True)
class Snapshot:
    """A map as it was at ``t_s`` (kept when a drive is asked to keep them)."""

    t_s: float
    geom: GridGeometry
    layers: dict[str, NDArray[np.float32]]
    robot_xy: tuple[float, float]


@dataclass
class Run:
    """What one drive produced: the accuracy sums, the snapshots and the LiDAR points seen (odom)."""

    accuracy: Accuracy
    snapshots: list[Snapshot] = field(default_factory=list)
    points: list[NDArray[np.float32]] = field(default_factory=list)


def drive(seed: int = 0, start_s_m: float = 21.0, duration_s: float = 28.0, stereo_depth: bool = True,
          snapshot_every_s: float = 1.0, keep_points: bool = False, tunables: Tunables | None = None,
          params: MapperParams | None = None, model_path: str | None = None) -> Run:
    """Drive ``duration_s`` [s] from ``start_s_m`` [m along the lap] with exact odometry; integrate every
    LiDAR scan (and, with ``stereo_depth``, every camera depth image), segment every camera image, and
    score a snapshot of the elevation and fused maps every ``snapshot_every_s``."""
    sim = SimParams(seed=seed, start_s_m=start_s_m,
                    odom=OdomParams(drift_xy_m_per_sqrt_m=0.0, drift_yaw_deg_per_sqrt_m=0.0))
    rig = Rig(sim)
    p = params or MapperParams()
    t = tunables or Tunables()
    emap = ElevationMap(p.elevation())
    model = SegmentationModel(model_path or DEFAULT_MODEL)
    evidence = Evidence()
    acc = Accuracy()
    latest_sem: dict[str, SemanticImage] = {}
    run = Run(acc)
    lidar_dt, cam_dt = 1.0 / sim.rate_hz, 1.0 / sim.camera_rate_hz
    cams = rig.cameras
    events = sorted([(k * lidar_dt, "lidar", "") for k in range(int(duration_s / lidar_dt))]
                    + [(k * cam_dt + i * cam_dt / len(cams), "camera", c) for k in range(int(duration_s / cam_dt))
                       for i, c in enumerate(cams)])
    next_snapshot = snapshot_every_s
    for t_s, kind, cam in events:
        cap = Capture(t_s, int(1e9) + int(t_s * 1e9))
        base = rig.odom_base(t_s)
        emap.recenter((float(base[0, 3]), float(base[1, 3])))
        if kind == "lidar":
            m = from_cloud(rig.cloud(cap), p, base[:3, 3])
            emap.integrate(m.points, m.variance, t_s, 0, m.origin if p.visibility else None)
            if keep_points:
                run.points.append(m.points)
        else:
            img = rig.image(cam, cap)
            if stereo_depth:
                dm = from_image(img, p, base[:3, 3])
                if dm is not None and len(dm.points):
                    emap.integrate(dm.points, dm.variance, t_s, 1)
            pred = model.predict(img.rgb)
            latest_sem[cam] = SemanticImage(stamp_ns=cap.stamp_ns, frame_id=img.frame_id, camera=cam,
                                            classes=pred.classes, confidence=pred.confidence, K=img.K,
                                            dist=img.dist, T_odom_camera=img.T_odom_camera, model=model.name,
                                            tier="sparse", density=0.0, latency_ms=pred.latency_ms)
        if t_s >= next_snapshot:
            next_snapshot += snapshot_every_s
            layers = _snapshot(emap, t_s, p, t, evidence, list(latest_sem.values()), base, rig, acc)
            if keep_points:
                run.snapshots.append(Snapshot(t_s, emap.geom, layers, (float(base[0, 3]), float(base[1, 3]))))
    return run


def _snapshot(emap: ElevationMap, t_s: float, p: MapperParams, t: Tunables, evidence: Evidence,
              sems: list[SemanticImage], base: NDArray[np.float64], rig: Rig, acc: Accuracy
              ) -> dict[str, NDArray[np.float32]]:
    g = emap.geom
    layers = emap.layers(t_s)
    layers.update(features(layers[L.ELEVATION], g.resolution_m, p))
    grid = GridMap(stamp_ns=0, frame_id="odom", resolution=g.resolution_m, origin=g.origin_xy_m, shape=g.shape,
                   robot_xy=(float(base[0, 3]), float(base[1, 3])), seq=0, layers=layers)
    cid, conf = evidence.update(grid, sems, t.appearance, t_s)
    layers.update(score_layers(grid, cid, conf, t, cameras_fresh=bool(sems)))
    truth = truth_on(g, rig.world, t_s, t, p.step_radius_cells, p.roughness_radius_cells)
    acc.add(g, layers, truth, grid.robot_xy, rig.world.patches())
    return layers


def evaluate(seed: int = 0, duration_s: float = 28.0, start_s_m: float = 21.0) -> dict[str, object]:
    """LiDAR-only and LiDAR + stereo runs over the same drive; their summaries side by side."""
    out: dict[str, object] = {"seed": seed, "duration_s": duration_s, "start_s_m": start_s_m}
    for name, stereo in (("lidar", False), ("lidar_stereo", True)):
        t0 = time.perf_counter()
        out[name] = drive(seed, start_s_m, duration_s, stereo_depth=stereo).accuracy.summary()
        out[name + "_wall_s"] = round(time.perf_counter() - t0, 1)
    return out
