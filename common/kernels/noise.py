"""Per-point height variance from sensor noise models (first-order error propagation).

All functions take points already in ``odom`` [m] and return the variance of each point's height
[m^2] as float32 (N,). The robot-pose term is added by :func:`pose_variance` where a pose covariance
is known.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]
FArr = NDArray[np.floating]


def _ray(points_odom: FArr, origin: FArr) -> tuple[F32, F32]:
    """Range r [m] and the squared vertical direction cosine uz^2 of each ray origin -> point (float32:
    ranges of a few hundred metres keep six significant digits, far finer than any sensor's noise)."""
    v = np.asarray(points_odom, np.float32) - np.asarray(origin, np.float32).reshape(1, 3)
    r2 = np.maximum(np.einsum("ij,ij->i", v, v), np.float32(1e-12))
    r = np.sqrt(r2)
    uz2 = v[:, 2] * v[:, 2] / r2
    return r, uz2


def lidar_variance(points_odom: FArr, origin: FArr, range_sigma_m: float, angular_sigma_rad: float) -> F32:
    """Height variance of LiDAR returns: range noise along the ray, angular noise across it.

    ``var_z = uz^2 * sigma_r^2 + (1 - uz^2) * (r * sigma_theta)^2`` with ``uz`` the ray's vertical
    direction cosine and ``r`` its range (VLP-16: sigma_r = 0.03 m).
    """
    r, uz2 = _ray(points_odom, origin)
    ra = r * np.float32(angular_sigma_rad)
    out: F32 = uz2 * np.float32(range_sigma_m**2) + (np.float32(1.0) - uz2) * ra * ra
    return out


def stereo_variance(points_odom: FArr, origin: FArr, depth_m: FArr, focal_px: float, baseline_m: float,
                    disparity_sigma_px: float | FArr) -> F32:
    """Height variance of stereo/depth points: ``sigma_z = z^2 * sigma_d / (f * B)`` along the ray.

    ``depth_m`` is each point's depth along the optical axis; ``disparity_sigma_px`` one value or one per
    point. The error lies along the viewing ray (scaled by range / depth) and is projected onto the
    vertical. ZED-2: B = 0.12 m, sigma_d = 0.15 px.
    """
    r, uz2 = _ray(points_odom, origin)
    z = np.maximum(np.asarray(depth_m, np.float64), 1e-6)
    sigma_ray = z**2 * np.asarray(disparity_sigma_px, np.float64) / (focal_px * baseline_m) * (r / z)
    out: F32 = (uz2 * sigma_ray**2).astype(np.float32)
    return out


def pose_variance(points_odom: FArr, base_xyz: FArr, pose_cov: FArr) -> F32:
    """Height variance from the robot-pose covariance (6x6 over x, y, z, roll, pitch, yaw in ``odom``).

    A small rotation (roll, pitch) about the base moves a point at offset (dx, dy) from it by
    ``dz = roll * dy - pitch * dx``; with ``J = [0, 0, 1, dy, -dx, 0]``, ``var_z = J cov J^T``.
    """
    d = np.asarray(points_odom, np.float64) - np.asarray(base_xyz, np.float64).reshape(1, 3)
    C = np.asarray(pose_cov, np.float64)
    J = np.zeros((len(d), 6))
    J[:, 2] = 1.0
    J[:, 3] = d[:, 1]
    J[:, 4] = -d[:, 0]
    var: F32 = np.einsum("ij,jk,ik->i", J, C, J).astype(np.float32)
    return var
