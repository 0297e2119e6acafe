"""The robustness report's photometric shifts do what their names say."""

from __future__ import annotations

import cv2
import numpy as np

from tools.segmentation.shifts import SHIFTS, blur, darker, gamma, hue, jpeg


def image() -> np.ndarray:
    rng = np.random.default_rng(0)
    base = cv2.resize(rng.integers(30, 220, (6, 8, 3), dtype=np.uint8), (64, 48), interpolation=cv2.INTER_NEAREST)
    return np.asarray(base, np.uint8)


def test_gamma_brightens_below_one_darkens_above_and_keeps_black_and_white() -> None:
    x = image()
    assert gamma(x, 0.6).mean() > x.mean() > gamma(x, 1.6).mean()
    ends = np.array([[[0, 255, 0]]], np.uint8)
    assert np.array_equal(gamma(ends, 0.6), ends) and np.array_equal(gamma(x, 1.0), x)


def test_hue_rotates_colour_and_keeps_value() -> None:
    red = np.full((4, 4, 3), (200, 40, 40), np.uint8)
    shifted = hue(red, 15.0)
    h0 = cv2.cvtColor(red, cv2.COLOR_RGB2HSV_FULL)[0, 0].astype(int)
    h1 = cv2.cvtColor(shifted, cv2.COLOR_RGB2HSV_FULL)[0, 0].astype(int)
    assert abs((h1[0] - h0[0]) % 256 - round(15 * 256 / 360)) <= 1 and abs(h1[2] - h0[2]) <= 2
    assert np.abs(hue(hue(red, 15.0), -15.0).astype(int) - red).max() <= 4


def test_blur_jpeg_and_darker() -> None:
    x = image()
    assert np.abs(np.diff(blur(x, 1.5).astype(int), axis=1)).mean() < np.abs(np.diff(x.astype(int), axis=1)).mean()
    j = jpeg(x, 30)
    assert j.shape == x.shape and not np.array_equal(j, x) and np.abs(j.astype(int) - x).mean() < 20
    assert abs(darker(x, 0.2).mean() - 0.8 * x.mean()) < 0.5


def test_the_report_has_the_seven_shifts_and_each_changes_the_image() -> None:
    assert list(SHIFTS) == ["gamma 0.6", "gamma 1.6", "hue +15 deg", "hue -15 deg", "blur 1.5 px", "JPEG 30",
                            "20 % darker"]
    x = image()
    for fn in SHIFTS.values():
        y = fn(x)
        assert y.shape == x.shape and y.dtype == np.uint8 and not np.array_equal(y, x)
