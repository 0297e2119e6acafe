"""Pinhole camera model with plumb-bob distortion: odom points -> pixels, depth / disparity -> points.

Camera points are in the optical frame (z forward, x right, y down) [m]. A pose ``T_odom_camera`` (4, 4)
maps optical-frame points into ``odom``. ``K`` is the (3, 3) intrinsic matrix [px]; ``dist`` is
``(k1, k2, p1, p2, k3)`` as in OpenCV (a 4-vector means k3 = 0; None or empty means no distortion).
Pixel ``(col, row)`` has its centre at ``(u, v) = (col, row)``, as in OpenCV.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import InvalidInput
from common.geometry import check_rigid

#: Points with an optical-frame depth at or below this [m] are not in front of the camera.
MIN_DEPTH_M = 1e-6


def _points(points: ArrayLike, what: str) -> NDArray[np.float64]:
    p = np.asarray(points, np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InvalidInput(what, f"shape {p.shape}, expected (N, 3)", "shape")
    return p


def _intrinsics(K: ArrayLike) -> NDArray[np.float64]:
    k = np.asarray(K, np.float64)
    if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise InvalidInput("K", f"expected finite (3, 3) with fx, fy > 0, got {k.tolist()}", "intrinsics")
    return k


def _distortion(dist: ArrayLike | None) -> NDArray[np.float64]:
    d = np.zeros(5) if dist is None else np.asarray(dist, np.float64).ravel()
    if d.size == 0:
        return np.zeros(5)
    if d.size not in (4, 5) or not np.all(np.isfinite(d)):
        raise InvalidInput("dist", f"expected (k1, k2, p1, p2[, k3]) finite, got {d.tolist()}", "intrinsics")
    return np.pad(d, (0, 5 - d.size))


def to_camera(points_odom: ArrayLike, T_odom_camera: ArrayLike) -> NDArray[np.float64]:
    """Points from ``odom`` into the camera's optical frame (applies the inverse of the pose).

    :param points_odom: (N, 3) [m] in ``odom``.
    :param T_odom_camera: (4, 4) pose of the optical frame in ``odom``.
    :returns: float64 (N, 3) [m] in the optical frame.
    :raises InvalidInput: on a wrong shape or a pose that is not a finite rigid transform.
    """
    p = _points(points_odom, "points_odom")
    T = check_rigid(np.asarray(T_odom_camera), "T_odom_camera")
    R, t = T[:3, :3], T[:3, 3]
    # p_cam = R^T (p - t), written for row vectors.
    return (p - t) @ R


def project(points_cam: ArrayLike, K: ArrayLike,
            dist: ArrayLike | None) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Pixel coordinates of optical-frame points, ``p = K [R|t] P`` with plumb-bob distortion.

    Distortion is applied to the normalised coordinates ``(x, y) = (X/Z, Y/Z)`` exactly as
    ``cv2.projectPoints`` does: ``r2 = x^2 + y^2``, radial ``1 + k1 r2 + k2 r2^2 + k3 r2^3``, tangential
    ``2 p1 x y + p2 (r2 + 2 x^2)`` and ``p1 (r2 + 2 y^2) + 2 p2 x y``; then ``(u, v, 1) = K (x', y', 1)``
    (a skew ``K[0, 1]`` is applied; OpenCV ignores it, which only matters for skewed ``K``).

    :param points_cam: (N, 3) [m] in the optical frame.
    :param K: (3, 3) intrinsics [px]; :param dist: ``(k1, k2, p1, p2[, k3])`` or None.
    :returns: ``uv`` float64 (N, 2) [px] and ``in_front`` bool (N,): ``Z > 1e-6`` and finite; ``uv`` is NaN
        where not in front.
    :raises InvalidInput: on wrong shapes or non-finite intrinsics.
    """
    p = _points(points_cam, "points_cam")
    k = _intrinsics(K)
    k1, k2, p1, p2, k3 = _distortion(dist)
    z = p[:, 2]
    in_front = np.isfinite(p).all(axis=1) & (z > MIN_DEPTH_M)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(in_front, p[:, 0] / z, np.nan)
        y = np.where(in_front, p[:, 1] / z, np.nan)
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    uv = np.empty((p.shape[0], 2))
    uv[:, 0] = k[0, 0] * xd + k[0, 1] * yd + k[0, 2]
    uv[:, 1] = k[1, 1] * yd + k[1, 2]
    return uv, in_front


class Projection(NamedTuple):
    """Where points land in an image; each field has one entry per point (N,)."""

    u: NDArray[np.float64]
    """Column coordinate [px], NaN where not in front."""
    v: NDArray[np.float64]
    """Row coordinate [px], NaN where not in front."""
    depth_m: NDArray[np.float64]
    """Optical-frame Z [m] of every point (<= 0 behind the camera)."""
    valid: NDArray[np.bool_]
    """In front and the nearest pixel lies inside the image."""
    col: NDArray[np.int64]
    """Nearest pixel column ``floor(u + 0.5)``, -1 where not valid."""
    row: NDArray[np.int64]
    """Nearest pixel row ``floor(v + 0.5)``, -1 where not valid."""


def project_to_image(points_odom: ArrayLike, K: ArrayLike, dist: ArrayLike | None, T_odom_camera: ArrayLike,
                     image_hw: tuple[int, int]) -> Projection:
    """Project ``odom`` points into an image of ``image_hw = (H, W)`` pixels.

    :param points_odom: (N, 3) [m] in ``odom``.
    :param K: (3, 3) intrinsics [px]; :param dist: plumb-bob coefficients or None.
    :param T_odom_camera: (4, 4) pose of the optical frame in ``odom``.
    :param image_hw: image height and width [px].
    :returns: :class:`Projection`. A point is valid when it is in front and its nearest pixel (rounded
        half up: ``col = floor(u + 0.5)``, ``row = floor(v + 0.5)``) satisfies 0 <= col < W, 0 <= row < H.
    :raises InvalidInput: on wrong shapes, a bad pose or bad intrinsics.
    """
    h, w = (int(n) for n in image_hw)
    cam = to_camera(points_odom, T_odom_camera)
    uv, in_front = project(cam, K, dist)
    with np.errstate(invalid="ignore"):
        colf = np.floor(uv[:, 0] + 0.5)
        rowf = np.floor(uv[:, 1] + 0.5)
        valid = in_front & (colf >= 0) & (colf < w) & (rowf >= 0) & (rowf < h)
    col = np.where(valid, colf, -1).astype(np.int64)
    row = np.where(valid, rowf, -1).astype(np.int64)
    return Projection(uv[:, 0], uv[:, 1], cam[:, 2], valid, col, row)


def depth_to_points(depth: ArrayLike, K: ArrayLike, stride: int = 1,
                    max_range_m: float | None = None) -> NDArray[np.float32]:
    """Back-project a depth image into optical-frame points (the inverse of :func:`project` without
    distortion: depth images are rectified).

    :param depth: (H, W) depth along the optical axis (Z) [m]; 0, NaN, inf and negative values mean none.
    :param K: (3, 3) intrinsics [px] of the depth image.
    :param stride: use every ``stride``-th row and column, starting at pixel (0, 0).
    :param max_range_m: if given, drop points farther than this from the optical centre
        (Euclidean range ``|P|`` [m], not depth).
    :returns: float32 (N, 3) [m], in row-major pixel order.
    :raises InvalidInput: on a wrong shape, bad intrinsics, ``stride < 1`` or ``max_range_m <= 0``.
    """
    d = np.asarray(depth, np.float32)
    if d.ndim != 2:
        raise InvalidInput("depth", f"shape {d.shape}, expected (H, W)", "shape")
    if isinstance(stride, bool) or int(stride) != stride or stride < 1:
        raise InvalidInput("stride", f"expected an integer >= 1, got {stride!r}")
    if max_range_m is not None and not max_range_m > 0:
        raise InvalidInput("max_range_m", f"expected > 0 or None, got {max_range_m!r}")
    k = _intrinsics(K)
    fx, skew, cx, fy, cy = k[0, 0], k[0, 1], k[0, 2], k[1, 1], k[1, 2]
    sub = d[::stride, ::stride]
    with np.errstate(invalid="ignore"):
        keep = np.isfinite(sub) & (sub > 0)
    rows, cols = np.nonzero(keep)
    z = sub[rows, cols].astype(np.float64)
    y_n = (rows * stride - cy) / fy
    x_n = (cols * stride - cx - skew * y_n) / fx
    pts = np.stack((x_n * z, y_n * z, z), axis=1)
    if max_range_m is not None:
        pts = pts[np.einsum("ij,ij->i", pts, pts) <= max_range_m * max_range_m]
    return pts.astype(np.float32)


def disparity_to_depth(disparity: ArrayLike, focal_px: float, baseline_m: float,
                       doffs_px: float = 0.0) -> NDArray[np.float32]:
    """Depth from stereo disparity: ``Z = f B / (d + doffs)``.

    :param disparity: disparity [px], any shape (typically (H, W)).
    :param focal_px: focal length [px]; :param baseline_m: stereo baseline [m].
    :param doffs_px: difference of the principal points' x of the two cameras [px] (Middlebury ``doffs``).
    :returns: float32 depth [m] of the shape of ``disparity``; NaN where ``d`` is not finite or
        ``d + doffs <= 0``.
    :raises InvalidInput: if ``focal_px`` or ``baseline_m`` is not finite and > 0.
    """
    for name, value in (("focal_px", focal_px), ("baseline_m", baseline_m)):
        if not (math.isfinite(value) and value > 0):
            raise InvalidInput(name, f"expected a finite value > 0, got {value!r}")
    d = np.asarray(disparity, np.float64) + float(doffs_px)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(np.isfinite(d) & (d > 0), (focal_px * baseline_m) / d, np.nan)
    return z.astype(np.float32)
