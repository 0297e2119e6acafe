"""Rectified stereo pair -> disparity (OpenCV semi-global matching) -> optical-frame points.

Images are rectified (epipolar lines are rows); the left image is the reference. Disparity
``d = u_left - u_right`` [px]; depth ``Z = f B / (d + doffs)`` with ``doffs`` the difference of the
two principal points' x (0 for a rig rectified to a common principal point; Middlebury's ``doffs``).
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from common.errors import InvalidInput
from common.kernels.projection import depth_to_points, disparity_to_depth

#: OpenCV's fixed-point disparity scale (StereoSGBM returns 16 * d as int16).
DISP_SCALE = 16.0
MODES = {"sgbm": cv2.STEREO_SGBM_MODE_SGBM, "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
         "hh": cv2.STEREO_SGBM_MODE_HH, "hh4": cv2.STEREO_SGBM_MODE_HH4}


def to_gray(image: NDArray[Any], what: str) -> NDArray[np.uint8]:
    """(H, W) uint8 from (H, W), (H, W, 1) or RGB (H, W, 3) uint8.

    :raises InvalidInput: on another shape or dtype.
    """
    a = np.asarray(image)
    if a.dtype != np.uint8:
        raise InvalidInput(what, f"dtype {a.dtype}, expected uint8", "dtype")
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim == 3 and a.shape[2] == 3:
        return np.asarray(cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_RGB2GRAY), np.uint8)
    if a.ndim != 2:
        raise InvalidInput(what, f"shape {a.shape}, expected (H, W) or (H, W, 3)", "shape")
    return np.ascontiguousarray(a)


def sgbm_disparity(left: NDArray[Any], right: NDArray[Any], num_disparities: int = 128, block_size: int = 5,
                   min_disparity: int = 0, mode: str = "3way", uniqueness_ratio: int = 10,
                   speckle_window_size: int = 100, speckle_range: int = 2,
                   disp12_max_diff: int = 1, prefilter_sigma_px: float = 0.0) -> NDArray[np.float32]:
    """Left-image disparity by OpenCV StereoSGBM, NaN where no reliable match was found.

    Smoothness penalties follow OpenCV's recommendation for grey images: ``P1 = 8 bs^2``,
    ``P2 = 32 bs^2`` (``bs = block_size``). Invalid pixels (no unique match, failed left-right check,
    removed speckles, and the left border where the search range leaves the image) are NaN.

    :param left: (H, W) grey or (H, W, 3) RGB uint8, rectified; :param right: the same shape.
    :param num_disparities: search range [px], a positive multiple of 16 (disparities
        ``min_disparity .. min_disparity + num_disparities - 1``).
    :param block_size: odd matching window side [px], 1..11 in practice.
    :param mode: ``sgbm`` (5 directions), ``3way`` (fast), ``hh`` (8 directions, full) or ``hh4``.
    :param uniqueness_ratio: margin [%] by which the best cost must beat the second best.
    :param speckle_window_size: largest region [px] of consistent disparity treated as a speckle
        (0 disables the filter); :param speckle_range: allowed disparity variation inside one [px].
    :param disp12_max_diff: left-right consistency tolerance [px] (negative disables the check).
    :param prefilter_sigma_px: Gaussian blur of both grey images before matching [px] (0: none), against
        pixel-wise sensor noise.
    :returns: float32 (H, W) disparity [px].
    :raises InvalidInput: on mismatched or unusable images or parameters.
    """
    gl, gr = to_gray(left, "left"), to_gray(right, "right")
    if gl.shape != gr.shape:
        raise InvalidInput("right", f"shape {gr.shape} differs from left {gl.shape}", "shape")
    if num_disparities < 16 or num_disparities % 16:
        raise InvalidInput("num_disparities", f"expected a positive multiple of 16, got {num_disparities}")
    if block_size < 1 or block_size % 2 == 0:
        raise InvalidInput("block_size", f"expected an odd value >= 1, got {block_size}")
    if mode not in MODES:
        raise InvalidInput("mode", f"expected one of {sorted(MODES)}, got {mode!r}")
    if gl.shape[1] <= min_disparity + num_disparities or gl.shape[0] < 1:
        raise InvalidInput("left", f"{gl.shape[1]} px wide: a search over {num_disparities} disparities from "
                           f"{min_disparity} needs more than {min_disparity + num_disparities}", "too_small")
    matcher = cv2.StereoSGBM.create(
        minDisparity=min_disparity, numDisparities=num_disparities, blockSize=block_size,
        P1=8 * block_size**2, P2=32 * block_size**2, disp12MaxDiff=disp12_max_diff,
        uniquenessRatio=uniqueness_ratio, speckleWindowSize=speckle_window_size, speckleRange=speckle_range,
        mode=MODES[mode])
    if prefilter_sigma_px > 0:
        gl = np.asarray(cv2.GaussianBlur(gl, (0, 0), prefilter_sigma_px), np.uint8)
        gr = np.asarray(cv2.GaussianBlur(gr, (0, 0), prefilter_sigma_px), np.uint8)
    raw = np.asarray(matcher.compute(gl, gr), np.int16)
    disp = raw.astype(np.float32) / DISP_SCALE
    disp[raw < min_disparity * DISP_SCALE] = np.nan
    return disp


def texture_levels(gray: NDArray[np.uint8], block_size: int) -> NDArray[np.float32]:
    """Standard deviation of the grey levels over each pixel's ``block_size`` square: how much texture a
    matching window has to work with (a flat patch matches anywhere along its row)."""
    g = np.asarray(gray, np.float32)
    k = (block_size, block_size)
    mu = cv2.boxFilter(g, cv2.CV_32F, k)
    var = cv2.boxFilter(g * g, cv2.CV_32F, k) - mu * mu
    return np.sqrt(np.maximum(var, 0.0)).astype(np.float32)


def reliable_disparity(disp: NDArray[np.float32], left: NDArray[Any], block_size: int, min_texture: float,
                       sigma_px: float) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Disparity kept where the matching window had at least ``min_texture`` grey levels of texture, and
    a standard deviation [px] per kept pixel: ``sqrt(sigma_px^2 + local variance)``, the local variance
    over the valid pixels of its 3 x 3 neighbourhood (a match that disagrees with its neighbours, or sits
    on a depth edge, is less certain). NaN where dropped.

    :param disp: (H, W) disparity [px], NaN = none (from :func:`sgbm_disparity`).
    :param left: the left image the disparity belongs to (grey or RGB uint8).
    :raises InvalidInput: on a shape mismatch or a bad image.
    """
    g = to_gray(left, "left")
    d = np.asarray(disp, np.float32)
    if d.shape != g.shape:
        raise InvalidInput("disparity", f"shape {d.shape} differs from the image's {g.shape}", "shape")
    out = np.where(texture_levels(g, block_size) >= min_texture, d, np.float32(np.nan)).astype(np.float32)
    valid = np.isfinite(out).astype(np.float32)
    v = np.where(valid > 0, out, 0.0).astype(np.float32)
    n = cv2.boxFilter(valid, cv2.CV_32F, (3, 3), normalize=False)
    s1 = cv2.boxFilter(v, cv2.CV_32F, (3, 3), normalize=False)
    s2 = cv2.boxFilter(v * v, cv2.CV_32F, (3, 3), normalize=False)
    with np.errstate(invalid="ignore", divide="ignore"):
        local = np.maximum(s2 / n - (s1 / n) ** 2, 0.0)
    sigma = np.sqrt(np.float32(sigma_px) ** 2 + np.nan_to_num(local, nan=0.0)).astype(np.float32)
    sigma[~np.isfinite(out)] = np.nan
    return out, sigma


def stereo_to_points(left: NDArray[Any], right: NDArray[Any], K: NDArray[np.floating], baseline_m: float,
                     doffs_px: float = 0.0, max_depth_m: float = 10.0, num_disparities: int = 128,
                     block_size: int = 5, stride: int = 1) -> NDArray[np.float32]:
    """Optical-frame points (z forward, x right, y down) of a rectified pair: SGBM, then
    ``Z = f B / (d + doffs)`` with ``f = K[0, 0]``, then back-projection through ``K``.

    :param K: (3, 3) intrinsics of the rectified left camera [px].
    :param baseline_m: distance between the optical centres [m].
    :param doffs_px: principal-point x offset between the cameras [px].
    :param max_depth_m: points with Z above this [m] are dropped (stereo depth error grows as Z^2).
    :param stride: keep every ``stride``-th row and column of the disparity image.
    :returns: float32 (N, 3) [m] in row-major pixel order.
    :raises InvalidInput: on bad images, intrinsics or parameters.
    """
    if not (math.isfinite(max_depth_m) and max_depth_m > 0):
        raise InvalidInput("max_depth_m", f"expected a finite value > 0, got {max_depth_m!r}")
    k = np.asarray(K, np.float64)
    if k.shape != (3, 3):
        raise InvalidInput("K", f"shape {k.shape}, expected (3, 3)", "intrinsics")
    disp = sgbm_disparity(left, right, num_disparities, block_size)
    depth = disparity_to_depth(disp, float(k[0, 0]), baseline_m, doffs_px)
    with np.errstate(invalid="ignore"):
        depth[~(depth <= max_depth_m)] = np.nan
    return depth_to_points(depth, k, stride=stride)
