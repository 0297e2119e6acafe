"""Photometric shifts for the robustness report: changes a real camera goes through that the training
augmentation does not make (gamma, a larger hue rotation, optical blur, heavy JPEG, underexposure).

Each is a pure function of an (H, W, 3) uint8 RGB image; :data:`SHIFTS` names the report's set.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Final

import cv2
import numpy as np
from numpy.typing import NDArray

U8 = NDArray[np.uint8]


def gamma(rgb: U8, g: float) -> U8:
    """``255 * (x / 255) ** g``: g < 1 brightens the shadows, g > 1 darkens them."""
    lut = np.clip(np.rint(255.0 * (np.arange(256) / 255.0) ** g), 0, 255).astype(np.uint8)
    return np.asarray(cv2.LUT(rgb, lut), np.uint8)


def hue(rgb: U8, degrees: float) -> U8:
    """Rotate every pixel's hue by ``degrees`` (saturation and value kept)."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL)
    hsv[..., 0] = ((hsv[..., 0].astype(np.int32) + int(round(degrees * 256 / 360))) % 256).astype(np.uint8)
    return np.asarray(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB_FULL), np.uint8)


def blur(rgb: U8, sigma_px: float) -> U8:
    """Gaussian blur of ``sigma_px`` (defocus, a dirty lens)."""
    return np.asarray(cv2.GaussianBlur(rgb, (0, 0), sigma_px), np.uint8)


def jpeg(rgb: U8, quality: int) -> U8:
    """Encode as JPEG at ``quality`` (0-100) and decode (a compressed camera stream)."""
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("JPEG decoding failed")
    return np.ascontiguousarray(np.asarray(bgr, np.uint8)[..., ::-1])


def darker(rgb: U8, share: float) -> U8:
    """Every level scaled by ``1 - share`` (underexposure)."""
    return np.asarray(np.rint(rgb.astype(np.float32) * (1.0 - share)), np.uint8)


#: The report's shifts, by name.
SHIFTS: Final[dict[str, Callable[[U8], U8]]] = {
    "gamma 0.6": lambda x: gamma(x, 0.6),
    "gamma 1.6": lambda x: gamma(x, 1.6),
    "hue +15 deg": lambda x: hue(x, 15.0),
    "hue -15 deg": lambda x: hue(x, -15.0),
    "blur 1.5 px": lambda x: blur(x, 1.5),
    "JPEG 30": lambda x: jpeg(x, 30),
    "20 % darker": lambda x: darker(x, 0.2),
}
