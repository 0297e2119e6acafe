"""``tools.datasets.sim``: split counts 70/15/15, label images that decode to class ids, determinism."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from common.classes import N_CLASSES, NAMES, UNKNOWN, labels_from_colors
from tools.datasets.sim import main, split_counts, split_of
from tta.cli import main as tta_main


def read_rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert bgr is not None, path
    return np.ascontiguousarray(bgr[..., ::-1])


@pytest.mark.parametrize(("n", "counts"), [(20, (14, 3, 3)), (100, (70, 15, 15)), (7, (5, 1, 1)), (1, (1, 0, 0))])
def test_split_counts_are_70_15_15(n: int, counts: tuple[int, int, int]) -> None:
    assert tuple(split_counts(n).values()) == counts
    splits = split_of(n, seed=3)
    assert [splits.count(s) for s in ("train", "val", "test")] == list(counts)
    assert split_of(n, seed=3) == splits


def test_dataset_writes_images_labels_and_a_manifest(tmp_path: Path) -> None:
    assert main(["--n", "20", "-o", str(tmp_path), "--seed", "2", "--log-level", "warning"]) == 0
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["seed"] == 2 and manifest["n"] == 20
    assert manifest["counts"] == {"train": 14, "val": 3, "test": 3}
    assert sorted(i for ids in manifest["ids"].values() for i in ids) == list(range(20))
    shares = manifest["class_pixel_share"]
    assert set(shares) == set(NAMES) and sum(shares.values()) == pytest.approx(1.0)
    assert shares["sky"] > 0.05 and shares["low_grass"] > 0.05
    seen: set[int] = set()
    for split, ids in manifest["ids"].items():
        assert sorted(p.stem for p in (tmp_path / split / "images").glob("*.png")) == [f"{i:06d}" for i in ids]
        for i in ids:
            rgb = read_rgb(tmp_path / split / "images" / f"{i:06d}.png")
            labels = labels_from_colors(read_rgb(tmp_path / split / "labels" / f"{i:06d}.png"))
            assert rgb.shape == (240, 320, 3) and labels.shape == (240, 320)
            assert labels.max() < N_CLASSES and not np.any(labels == UNKNOWN)
            seen |= set(np.unique(labels).tolist())
    assert len(seen) >= 5


def test_the_same_seed_writes_the_same_bytes(tmp_path: Path) -> None:
    for name in ("a", "b"):
        assert tta_main(["sim", "dataset", "--n", "4", "-o", str(tmp_path / name), "--seed", "9"]) == 0
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*.png"))
    assert len(files) == 8
    for f in files:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()


def test_a_bad_count_is_refused(tmp_path: Path) -> None:
    assert main(["--n", "0", "-o", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x" / "manifest.json").exists()
