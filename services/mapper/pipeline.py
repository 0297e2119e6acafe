"""From sensor messages to map measurements: points in odom with per-point height variance.

Pure functions over decoded messages (no I/O), shared by the mapper service and ``tta map``.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import NDArray

from common.elevation import ElevationMap
from common.errors import InvalidInput
from common.geometry import GridGeometry, check_rigid, transform_points
from common.kernels.features import compute_features
from common.kernels.noise import lidar_variance, pose_variance, stereo_variance
from common.kernels.projection import depth_to_points, disparity_to_depth
from common.kernels.stereo import sgbm_disparity
from common.messages import Image, PointCloud, StereoPair
from services.mapper.settings import MapperParams

if TYPE_CHECKING:
    from services.mapper.readers import Scan

F32 = NDArray[np.float32]


@dataclass(frozen=True)
class Measurement:
    """Points of one message in odom [m], their height variances [m^2], the sensor origin."""

    points: F32
    variance: F32
    origin: NDArray[np.float64]
    kind: Literal["lidar", "stereo", "depth"]


def _pose_term(points: F32, variance: F32, base_xyz: NDArray[np.float64] | None,
               pose_cov: NDArray[np.float64] | None) -> F32:
    if pose_cov is None or base_xyz is None:
        return variance
    return variance + pose_variance(points, base_xyz, pose_cov)


def check_points(pts: NDArray[np.float32], p: MapperParams) -> NDArray[np.float32]:
    """Input checks of DESIGN.md section 6 for a cloud; raises InvalidInput."""
    if len(pts) == 0:
        raise InvalidInput("points", "empty cloud", "empty")
    if len(pts) > p.max_points:
        raise InvalidInput("points", f"{len(pts)} points, limit {p.max_points}", "too_large")
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        if p.nonfinite_points == "reject":
            raise InvalidInput("points", f"{int((~finite).sum())} non-finite points", "nonfinite")
        pts = pts[finite]
    return pts


def from_cloud(msg: PointCloud, p: MapperParams, base_xyz: NDArray[np.float64] | None = None,
               odom_cov: NDArray[np.float64] | None = None) -> Measurement:
    """A PointCloud as a measurement; LiDAR or stereo noise model by ``kind``."""
    pts = check_points(msg.points, p)
    T = check_rigid(msg.T_odom_sensor, "T_odom_sensor")
    world = transform_points(T, pts)
    origin = T[:3, 3].copy()
    if msg.kind == "lidar":
        var = lidar_variance(world, origin, p.lidar_range_sigma_m, p.lidar_angular_sigma_rad)
    else:
        depth = np.linalg.norm(pts, axis=1)
        var = stereo_variance(world, origin, depth, p.stereo_focal_px, p.stereo_baseline_m,
                              p.stereo_disparity_sigma_px)
    cov = msg.pose_cov if msg.pose_cov is not None else odom_cov
    return Measurement(world, _pose_term(world, var, base_xyz if base_xyz is not None else origin, cov),
                       origin, msg.kind)


def from_depth(depth: F32, K: NDArray[np.float64], T_odom_camera: NDArray[np.float64], p: MapperParams,
               kind: Literal["stereo", "depth"] = "depth", base_xyz: NDArray[np.float64] | None = None,
               odom_cov: NDArray[np.float64] | None = None) -> Measurement:
    """A metric depth image (optical frame) as a measurement, with the stereo noise model."""
    T = check_rigid(T_odom_camera, "T_odom_camera")
    cam = depth_to_points(depth, K, stride=p.depth_stride, max_range_m=p.depth_max_range_m)
    world = transform_points(T, cam)
    origin = T[:3, 3].copy()
    var = stereo_variance(world, origin, cam[:, 2], float(K[0, 0]), p.stereo_baseline_m,
                          p.stereo_disparity_sigma_px)
    return Measurement(world, _pose_term(world, var, base_xyz, odom_cov), origin, kind)


def from_image(msg: Image, p: MapperParams, base_xyz: NDArray[np.float64] | None = None,
               odom_cov: NDArray[np.float64] | None = None) -> Measurement | None:
    """An Image's depth channel as a measurement; None when it has no depth."""
    if msg.depth is None:
        return None
    return from_depth(msg.depth, msg.K, msg.T_odom_camera, p, "depth", base_xyz, odom_cov)


def from_stereo(msg: StereoPair, p: MapperParams, base_xyz: NDArray[np.float64] | None = None,
                odom_cov: NDArray[np.float64] | None = None) -> Measurement:
    """A rectified pair: semi-global matching -> disparity -> depth -> measurement."""
    disp = sgbm_disparity(msg.left, msg.right, num_disparities=p.sgbm_num_disparities,
                          block_size=p.sgbm_block_size)
    depth = disparity_to_depth(disp, float(msg.K[0, 0]), msg.baseline_m)
    return from_depth(depth, msg.K, msg.T_odom_camera, p, "stereo", base_xyz, odom_cov)


def features(elev: F32, resolution_m: float, p: MapperParams) -> dict[str, F32]:
    """The geometric feature layers of an elevation layer."""
    return compute_features(elev, resolution_m, step_radius_cells=p.step_radius_cells,
                            roughness_radius_cells=p.roughness_radius_cells)


def fit_geometry(bounds_xy: tuple[float, float, float, float], resolution_m: float) -> GridGeometry:
    """A lattice-aligned grid covering ``(xmin, ymin, xmax, ymax)`` [m] with one cell to spare each side."""
    xmin, ymin, xmax, ymax = bounds_xy
    length = (xmax - xmin + 2 * resolution_m, ymax - ymin + 2 * resolution_m)
    return GridGeometry.centered(((xmin + xmax) / 2, (ymin + ymax) / 2), length, resolution_m)


def map_scans(scans: Iterable[Scan], resolution_m: float = 0.05, length_m: tuple[float, float] | None = None,
              center_xy_m: tuple[float, float] | None = None, params: MapperParams | None = None
              ) -> tuple[GridGeometry, dict[str, F32]]:
    """Integrate recorded scans into one map (offline). Without ``length_m``/``center_xy_m`` the map
    is fitted to the data's xy extent. Non-finite points are dropped. Returns the grid and all layers
    (base layers and features).

    The work happens in a local frame whose origin is the first scan's position (on the cell lattice),
    so georeferenced data (coordinates near 1e6 m) keeps millimetre precision in float32. A scan whose
    sensor position is unknown (``sensor_origin_known`` False: airborne tiles) gets the vertical range
    noise for every point and no ray clearing.
    """
    scans = list(scans)
    if not scans:
        raise InvalidInput("scans", "no points to map", "empty")
    base = params or MapperParams(resolution_m=resolution_m, nonfinite_points="drop", max_points=2**62)
    offset = np.round(np.asarray(scans[0].T_odom_sensor, np.float64)[:2, 3] / resolution_m) * resolution_m
    measurements = [m for m in (_local_measurement(s, offset, base) for s in scans) if len(m[0].points)]
    if not measurements:
        raise InvalidInput("scans", "no points to map", "empty")
    local_center = None if center_xy_m is None else (center_xy_m[0] - offset[0], center_xy_m[1] - offset[1])
    if length_m is None or local_center is None:
        allp = np.concatenate([m.points[:, :2] for m, _ in measurements])
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        fit = fit_geometry((float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])), resolution_m)
        length_m = length_m or fit.length_m
        local_center = local_center or fit.center_xy_m
    length_m = (round(length_m[0] / resolution_m) * resolution_m, round(length_m[1] / resolution_m) * resolution_m)
    p = base.model_copy(update={"resolution_m": resolution_m, "length_m": length_m})
    emap = ElevationMap(p.elevation(), local_center)
    now = time.monotonic()
    for m, origin_known in measurements:
        clear = m.kind == "lidar" and p.visibility and origin_known
        emap.integrate(m.points, m.variance, now, 0, m.origin if clear else None)
    layers = emap.layers(now)
    g = emap.geom
    geom = GridGeometry(g.resolution_m, g.shape, (g.origin_xy_m[0] + offset[0], g.origin_xy_m[1] + offset[1]),
                        g.frame_id)
    return geom, {**layers, **features(layers["elevation"], resolution_m, p)}


def _local_measurement(s: Scan, offset: NDArray[np.float64], p: MapperParams) -> tuple[Measurement, bool]:
    T = np.array(s.T_odom_sensor, np.float64)
    T[:2, 3] -= offset
    cloud = PointCloud(stamp_ns=s.stamp_ns, frame_id=s.sensor, sensor=s.sensor, kind=s.kind,
                       points=np.asarray(s.points, np.float32), T_odom_sensor=T)
    m = from_cloud(cloud, p)
    if not s.sensor_origin_known:
        m = Measurement(m.points, np.full(len(m.points), p.lidar_range_sigma_m**2, np.float32), m.origin, m.kind)
    return m, s.sensor_origin_known
