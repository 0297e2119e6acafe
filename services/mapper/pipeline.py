"""From sensor messages to map measurements: points in odom with per-point height variance.

Pure functions over decoded messages (no I/O); :class:`services.mapper.core.MapBuilder` calls them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from common.errors import InvalidInput
from common.geometry import check_rigid, transform_points
from common.kernels.noise import lidar_variance, pose_variance, stereo_variance
from common.kernels.projection import depth_to_points, disparity_to_depth
from common.kernels.stereo import reliable_disparity, sgbm_disparity
from common.messages import Image, PointCloud, StereoPair
from services.mapper.settings import MapperParams

F32 = NDArray[np.float32]


@dataclass(frozen=True)
class Measurement:
    """Points of one message in odom [m], their height variances [m^2], the sensor origin in odom [m]
    (None when unknown: then no ray clearing)."""

    points: F32
    variance: F32
    origin: NDArray[np.float64] | None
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
    if np.isfinite(pts).all():  # one pass over the flat array; the per-row test only when needed
        return pts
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
               odom_cov: NDArray[np.float64] | None = None, disparity_sigma_px: F32 | None = None,
               max_range_m: float | None = None) -> Measurement:
    """A metric depth image (optical frame) as a measurement, with the stereo noise model; with
    ``disparity_sigma_px`` (H, W), each pixel's own disparity deviation instead of the configured one."""
    T = check_rigid(T_odom_camera, "T_odom_camera")
    s = p.depth_stride
    cam = depth_to_points(depth, K, stride=s)
    sigma: float | NDArray[np.float32] = p.stereo_disparity_sigma_px
    if disparity_sigma_px is not None:
        sub = np.asarray(depth, np.float32)[::s, ::s]
        with np.errstate(invalid="ignore"):
            keep = np.isfinite(sub) & (sub > 0)  # the pixels depth_to_points kept, in the same order
        sigma = np.asarray(disparity_sigma_px, np.float32)[::s, ::s][keep]
    limit = p.depth_max_range_m if max_range_m is None else min(max_range_m, p.depth_max_range_m)
    near = np.einsum("ij,ij->i", cam, cam) <= limit * limit
    cam = cam[near]
    if not isinstance(sigma, float):
        sigma = sigma[near]
    world = transform_points(T, cam)
    origin = T[:3, 3].copy()
    var = stereo_variance(world, origin, cam[:, 2], float(K[0, 0]), p.stereo_baseline_m, sigma)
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
                          block_size=p.sgbm_block_size, uniqueness_ratio=p.sgbm_uniqueness_ratio,
                          prefilter_sigma_px=p.sgbm_prefilter_sigma_px)
    disp, sigma = reliable_disparity(disp, msg.left, p.sgbm_block_size, p.sgbm_min_texture,
                                     p.sgbm_disparity_sigma_px)
    depth = disparity_to_depth(disp, float(msg.K[0, 0]), msg.baseline_m)
    return from_depth(depth, msg.K, msg.T_odom_camera, p, "stereo", base_xyz, odom_cov, sigma, p.sgbm_max_range_m)
