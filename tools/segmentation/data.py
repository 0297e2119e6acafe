"""Training data for the segmentation networks: any ``images/`` + Table-1 colour-coded ``labels/`` layout,
and the augmentation (numpy and OpenCV only, so it is testable without torch).

Accepted layouts (``tta sim dataset`` writes the first):

- ``DIR/{train,val,test}/images/NAME.png`` with ``DIR/{train,val,test}/labels/NAME.png``;
- ``DIR/images/NAME.*`` with ``DIR/labels/NAME.png`` (one split; pass it as ``--data DIR``).

A label image is colour-coded as :data:`common.classes.COLORS_RGB`; colours outside the table become
255 (ignored in the loss and in the metrics).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Final

import cv2
import numpy as np
from numpy.typing import NDArray

from common.classes import UNKNOWN, labels_from_colors
from common.errors import ConfigError

IMAGE_SUFFIXES: Final = (".png", ".jpg", ".jpeg", ".bmp")
#: ImageNet statistics, the normalisation of every shipped network ((x/255 - mean) / std).
MEAN: Final = (0.485, 0.456, 0.406)
STD: Final = (0.229, 0.224, 0.225)


def split_dir(root: Path, split: str | None) -> Path:
    """``root/split`` when it has ``images/``, else ``root`` itself (single-split layout)."""
    if split is not None and (root / split / "images").is_dir():
        return root / split
    if (root / "images").is_dir():
        return root
    raise ConfigError(f"{root}: expected {root}/{split}/images and labels (or {root}/images and labels)")


def pairs(root: Path, split: str | None = None) -> list[tuple[Path, Path]]:
    """(image, label) paths of one split, sorted by name; a missing label is an error naming it."""
    d = split_dir(root, split)
    out = []
    for img in sorted(p for p in (d / "images").iterdir() if p.suffix.lower() in IMAGE_SUFFIXES):
        lab = d / "labels" / f"{img.stem}.png"
        if not lab.is_file():
            raise ConfigError(f"{img}: no label image {lab}")
        out.append((img, lab))
    if not out:
        raise ConfigError(f"{d / 'images'}: no images")
    return out


def read_image(path: Path, flags: int = cv2.IMREAD_COLOR) -> NDArray[np.generic]:
    """An image file as OpenCV reads it with ``flags``; raises ConfigError when missing or unreadable."""
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise ConfigError(f"{path}: not a readable image")
    return np.asarray(img)


def read_rgb(path: Path) -> NDArray[np.uint8]:
    """An image file as (H, W, 3) uint8 RGB; raises ConfigError when unreadable."""
    return np.ascontiguousarray(np.asarray(read_image(path), np.uint8)[..., ::-1])


def read_labels(path: Path) -> NDArray[np.uint8]:
    """A Table-1 colour-coded label image as (H, W) class ids (255 for other colours)."""
    return labels_from_colors(read_rgb(path))


def load(root: Path, split: str | None, limit: int | None = None) -> tuple[list[NDArray[np.uint8]],
                                                                            list[NDArray[np.uint8]]]:
    """All images and label maps of a split, in memory (the data sets here are small)."""
    ps = pairs(root, split)[:limit]
    images, labels = [read_rgb(i) for i, _ in ps], [read_labels(lab) for _, lab in ps]
    for (ip, _), im, lab in zip(ps, images, labels, strict=True):
        if im.shape[:2] != lab.shape:
            raise ConfigError(f"{ip}: image {im.shape[:2]} and label {lab.shape} differ in size")
    return images, labels


def normalise(rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
    """(H, W, 3) uint8 -> (3, H, W) float32, ``(x/255 - MEAN) / STD``."""
    x = (rgb.astype(np.float32) / np.float32(255.0) - np.asarray(MEAN, np.float32)) / np.asarray(STD, np.float32)
    return np.ascontiguousarray(x.transpose(2, 0, 1))


@dataclass(frozen=True, slots=True)
class Augment:
    """Random scale + crop to ``size`` (H, W), horizontal flip, colour jitter, blur and noise.

    Vertical flips are left out on purpose: sky above ground is part of what the classes mean.
    With probability ``focus_p``, a crop of an image that shows one of the ``focus`` classes is placed
    around a random pixel of them (rare, small classes such as person or mud otherwise fall outside
    most crops).
    """

    size: tuple[int, int]
    scale: tuple[float, float] = (0.75, 1.25)
    focus: tuple[int, ...] = ()
    focus_p: float = 0.5
    flip_p: float = 0.5
    brightness: float = 0.25
    contrast: float = 0.25
    saturation: float = 0.25
    hue_deg: float = 6.0
    blur_p: float = 0.3
    noise_p: float = 0.5
    noise_sigma: float = 6.0

    def __call__(self, rgb: NDArray[np.uint8], lab: NDArray[np.uint8],
                 rng: np.random.Generator) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        rgb, lab = self._scale_crop(rgb, lab, rng)
        if rng.random() < self.flip_p:
            rgb, lab = rgb[:, ::-1], lab[:, ::-1]
        rgb = self._colour(np.ascontiguousarray(rgb), rng)
        if rng.random() < self.blur_p:
            k = int(rng.choice([3, 5]))
            rgb = np.asarray(cv2.GaussianBlur(rgb, (k, k), 0), np.uint8)
        if rng.random() < self.noise_p:
            noisy = rgb.astype(np.float32) + rng.normal(0.0, self.noise_sigma, rgb.shape).astype(np.float32)
            rgb = np.clip(noisy, 0, 255).astype(np.uint8)
        return np.ascontiguousarray(rgb), np.ascontiguousarray(lab)

    def _scale_crop(self, rgb: NDArray[np.uint8], lab: NDArray[np.uint8],
                    rng: np.random.Generator) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        s = float(rng.uniform(*self.scale))
        h, w = max(1, round(rgb.shape[0] * s)), max(1, round(rgb.shape[1] * s))
        rgb = np.asarray(cv2.resize(rgb, (w, h), interpolation=cv2.INTER_LINEAR), np.uint8)
        lab = np.asarray(cv2.resize(lab, (w, h), interpolation=cv2.INTER_NEAREST), np.uint8)
        ch, cw = self.size
        if h < ch or w < cw:  # pad: image with 0, labels with "ignore"
            ph, pw = max(0, ch - h), max(0, cw - w)
            rgb = np.asarray(cv2.copyMakeBorder(rgb, 0, ph, 0, pw, cv2.BORDER_CONSTANT, value=(0, 0, 0)), np.uint8)
            lab = np.asarray(cv2.copyMakeBorder(lab, 0, ph, 0, pw, cv2.BORDER_CONSTANT, value=UNKNOWN), np.uint8)
            h, w = lab.shape
        y, x = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
        if self.focus and rng.random() < self.focus_p:
            ys, xs = np.nonzero(np.isin(lab, self.focus))
            if len(ys):  # a crop that holds a random focus pixel, anywhere inside it
                k = int(rng.integers(len(ys)))
                y = int(rng.integers(max(0, ys[k] - ch + 1), min(ys[k], h - ch) + 1))
                x = int(rng.integers(max(0, xs[k] - cw + 1), min(xs[k], w - cw) + 1))
        return rgb[y:y + ch, x:x + cw], lab[y:y + ch, x:x + cw]

    def _colour(self, rgb: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
        out = rgb.astype(np.float32)
        if self.hue_deg > 0 or self.saturation > 0:  # the HSV round trip is lossy: only when asked for
            hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV).astype(np.float32)
            hsv[..., 0] = (hsv[..., 0] + rng.uniform(-self.hue_deg, self.hue_deg) / 2.0) % 180.0  # OpenCV: deg/2
            hsv[..., 1] *= 1.0 + rng.uniform(-self.saturation, self.saturation)
            out = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32)
        if self.contrast == 0 and self.brightness == 0:
            return out.astype(np.uint8)
        mean = out.mean()
        out = (out - mean) * (1.0 + rng.uniform(-self.contrast, self.contrast)) + mean
        out *= 1.0 + rng.uniform(-self.brightness, self.brightness)
        return np.asarray(np.clip(out, 0, 255), np.uint8)
