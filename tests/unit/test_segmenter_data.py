"""Training data layout, augmentation and the accuracy metrics (no torch needed)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from common.classes import N_CLASSES, UNKNOWN, colorize
from common.errors import ConfigError
from tools.segmentation.data import Augment, load, normalise, pairs
from tools.segmentation.metrics import confusion, scores


def write_layout(root: Path, n: int = 3, split: str | None = "train") -> None:
    d = root / split if split else root
    (d / "images").mkdir(parents=True)
    (d / "labels").mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(n):
        ids = rng.integers(0, N_CLASSES, (24, 32), dtype=np.uint8)
        cv2.imwrite(str(d / "images" / f"{i:06d}.png"), rng.integers(0, 256, (24, 32, 3), dtype=np.uint8))
        cv2.imwrite(str(d / "labels" / f"{i:06d}.png"), colorize(ids)[..., ::-1])


def test_split_and_flat_layouts(tmp_path: Path) -> None:
    write_layout(tmp_path / "a", 3, "train")
    write_layout(tmp_path / "b", 2, None)
    assert len(pairs(tmp_path / "a", "train")) == 3
    assert len(pairs(tmp_path / "b", "train")) == 2  # no train/: the folder itself
    images, labels = load(tmp_path / "a", "train")
    assert images[0].shape == (24, 32, 3) and labels[0].shape == (24, 32) and labels[0].max() < N_CLASSES
    with pytest.raises(ConfigError, match="images"):
        pairs(tmp_path / "nothing", "train")


def test_missing_label_is_named(tmp_path: Path) -> None:
    write_layout(tmp_path, 2, "train")
    (tmp_path / "train" / "labels" / "000001.png").unlink()
    with pytest.raises(ConfigError, match="000001.png"):
        pairs(tmp_path, "train")


def test_augment_keeps_image_and_labels_aligned() -> None:
    # Labels = a function of position only; an aligned crop/flip keeps image == colorize(labels).
    ids = (np.arange(64)[None, :] // 8 % N_CLASSES).astype(np.uint8).repeat(48, 0)
    rgb = colorize(ids)
    aug = Augment(size=(32, 40), brightness=0, contrast=0, saturation=0, hue_deg=0, blur_p=0, noise_p=0,
                  scale=(1.0, 1.0), flip_p=0.5)
    rng = np.random.default_rng(1)
    for _ in range(20):
        a_rgb, a_lab = aug(rgb, ids, rng)
        assert a_rgb.shape == (32, 40, 3) and a_lab.shape == (32, 40) and a_rgb.dtype == np.uint8
        np.testing.assert_array_equal(a_rgb, colorize(a_lab))


def test_augment_pads_small_images_with_ignore_and_changes_colours() -> None:
    rgb = np.full((20, 20, 3), 120, np.uint8)
    lab = np.zeros((20, 20), np.uint8)
    a_rgb, a_lab = Augment(size=(32, 32), scale=(1.0, 1.0))(rgb, lab, np.random.default_rng(0))
    assert a_lab.shape == (32, 32) and (a_lab == UNKNOWN).any() and (a_lab == 0).sum() == 400
    outs = {Augment(size=(16, 16), scale=(1.0, 1.0))(rgb, lab, np.random.default_rng(s))[0].mean() for s in range(5)}
    assert len(outs) > 1


def test_normalise_is_channels_first_imagenet() -> None:
    x = normalise(np.zeros((4, 5, 3), np.uint8))
    assert x.shape == (3, 4, 5) and x.dtype == np.float32
    assert x[0, 0, 0] == pytest.approx(-0.485 / 0.229)


def test_metrics_on_a_known_case() -> None:
    truth = np.array([[0, 0, 1, 1], [2, 2, UNKNOWN, UNKNOWN]], np.uint8)
    pred = np.array([[0, 1, 1, 1], [2, 255, 0, 0]], np.uint8)
    cm = confusion(truth, pred)
    s = scores(cm)
    assert s.pixels == 6
    assert s.pixel_accuracy == pytest.approx(4 / 6)
    assert s.iou["sky"] == pytest.approx(1 / 2)  # tp 1, truth 2, predicted 1
    assert s.iou["vegetation"] == pytest.approx(2 / 3)  # tp 2, truth 2, predicted 3
    assert s.iou["objects"] == pytest.approx(1 / 2)  # tp 1, truth 2 (one predicted unknown), predicted 1
    assert np.isnan(s.iou["person"])
    assert s.mean_iou == pytest.approx((1 / 2 + 2 / 3 + 1 / 2) / 3)


def test_focus_crops_hold_a_rare_class_pixel() -> None:
    lab = np.full((120, 160), 12, np.uint8)
    lab[100, 150] = 3  # one person pixel in a corner
    rgb = np.zeros((120, 160, 3), np.uint8)
    plain = Augment(size=(32, 32), scale=(1.0, 1.0), flip_p=0.0)
    focused = Augment(size=(32, 32), scale=(1.0, 1.0), flip_p=0.0, focus=(3,), focus_p=1.0)
    hits_plain = sum(3 in plain(rgb, lab, np.random.default_rng(s))[1] for s in range(40))
    assert all(3 in focused(rgb, lab, np.random.default_rng(s))[1] for s in range(40))
    assert hits_plain < 10
    # without the class in the image, focus changes nothing
    assert focused(rgb, np.full_like(lab, 12), np.random.default_rng(0))[1].shape == (32, 32)
