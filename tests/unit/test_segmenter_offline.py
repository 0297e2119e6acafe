"""``tta segment``: offline images to Table-1 colour-coded PNGs, with a forced tier or the density rule."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from common.classes import colorize, labels_from_colors
from tta import cli as offline

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def sim_image(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    from services.sim.rig import Rig
    from services.sim.settings import SimParams
    from tools.datasets.sim import sample

    f = sample(Rig(SimParams(seed=0, camera={"style": "flat"})), 0, 1)  # the prototype is exact on flat colours
    p = tmp_path_factory.mktemp("img") / "frame.png"
    cv2.imwrite(str(p), f.rgb[..., ::-1])
    return p, f.class_ids


@pytest.fixture(scope="module")
def photo_image(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    """The same sample in the simulator's default, photometric style (what the shipped networks learned)."""
    from services.sim.rig import Rig
    from services.sim.settings import SimParams
    from tools.datasets.sim import sample

    f = sample(Rig(SimParams(seed=0, camera={"style": "photometric"})), 0, 1)
    p = tmp_path_factory.mktemp("photo") / "frame.png"
    cv2.imwrite(str(p), f.rgb[..., ::-1])
    return p, f.class_ids


def read_classes(path: Path) -> np.ndarray:
    return labels_from_colors(np.ascontiguousarray(cv2.imread(str(path))[..., ::-1]))


def test_prototype_everywhere_reproduces_the_labels(sim_image: tuple[Path, np.ndarray], tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TTA_SEGMENTER__MODEL_PATH", str(ROOT / "models" / "prototype.onnx"))
    path, truth = sim_image
    assert offline.main(["segment", str(path), "-o", str(tmp_path / "out")]) == 0
    out = read_classes(tmp_path / "out" / "frame.png")
    assert out.shape == truth.shape and float(np.mean(out == truth)) > 0.99
    np.testing.assert_array_equal(colorize(out), cv2.imread(str(tmp_path / "out" / "frame.png"))[..., ::-1])


@pytest.mark.parametrize("tier", ["sparse", "moderate", "dense", None])
def test_shipped_slots_segment_offline(photo_image: tuple[Path, np.ndarray], tmp_path: Path, tier: str | None) -> None:
    path, truth = photo_image
    args = ["segment", str(path), "-o", str(tmp_path)] + (["--tier", tier] if tier else [])
    assert offline.main(args) == 0
    out = read_classes(tmp_path / "frame.png")
    assert (out != 255).all() and float(np.mean(out == truth)) > 0.6  # trained nets: see docs/segmentation.md


def test_unreadable_image_fails_with_exit_code(tmp_path: Path) -> None:
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    assert offline.main(["segment", str(bad), "-o", str(tmp_path / "o")]) == 1
