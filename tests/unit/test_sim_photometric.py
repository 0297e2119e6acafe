"""The photometric camera: labels not recoverable from colour, light and shadow where the sun puts them,
sky, exposure and determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.classes import COLORS_RGB, N_CLASSES, TerrainClass
from services.sim.photometric import (
    Exposure,
    Lighting,
    draw_exposure,
    draw_look,
    finish,
    linear_to_srgb8,
    srgb_to_linear,
    textures,
)
from services.sim.rig import Capture, Rig
from services.sim.settings import SimParams
from tools.datasets.sim import sample
from tools.segmentation.metrics import confusion, scores

PHOTO = {"style": "photometric"}


def nearest_colour(rgb: np.ndarray) -> np.ndarray:
    """The prototype's rule: the class whose Table-1 colour is nearest."""
    pal = np.asarray(COLORS_RGB, np.float32)
    d = ((rgb.reshape(-1, 1, 3).astype(np.float32) - pal[None]) ** 2).sum(-1)
    return np.asarray(d.argmin(1).reshape(rgb.shape[:2]), np.uint8)


@pytest.fixture(scope="module")
def frames() -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    for course in ("lanes", "blocks"):
        rig = Rig(SimParams(seed=0, course=course, camera=PHOTO))
        out += [(f.rgb, f.class_ids) for f in (sample(rig, 1, i) for i in range(6))]
    return out


def test_label_colours_cannot_be_read_back_from_the_pixels(frames: list[tuple[np.ndarray, np.ndarray]]) -> None:
    c = sum(confusion(lab, nearest_colour(rgb)) for rgb, lab in frames)
    assert scores(c).mean_iou < 0.30  # measured on the 180-image test split: 0.009
    flat = Rig(SimParams(seed=0, camera={"style": "flat"}))
    f = sample(flat, 1, 0)
    assert (nearest_colour(f.rgb) == f.class_ids).mean() > 0.99  # the flat style is the colour lookup


def test_frames_are_a_pure_function_of_seed_and_pose() -> None:
    a, b = (Rig(SimParams(seed=3, camera=PHOTO)) for _ in range(2))
    c = Capture(2.0, 0)
    assert np.array_equal(a.frame("front", c).rgb, b.frame("front", c).rgb)
    assert np.array_equal(sample(a, 4, 2).rgb, sample(b, 4, 2).rgb)
    assert not np.array_equal(sample(a, 4, 2).rgb, sample(a, 5, 2).rgb)  # another look


def test_both_eyes_of_a_pair_share_the_frame_exposure() -> None:
    rig = Rig(SimParams(seed=1, camera=PHOTO))
    c = Capture(5.0, 0)
    left, right = rig.frame("front", c, with_depth=False).rgb, rig.frame("front", c, right=True, with_depth=False).rgb
    # 12 cm apart the two views hold the same scene under the same exposure: mean levels within 2 %
    assert abs(left.mean() - right.mean()) < 0.02 * left.mean()
    assert not np.array_equal(left, right)


def test_a_block_casts_its_shadow_away_from_the_sun() -> None:
    h = np.zeros((200, 200), np.float32)
    h[90:110, 90:110] = 1.0  # a 40 cm block, 1 m tall, on 2 cm cells
    look = draw_look(np.random.default_rng(0))
    sun = np.array([1.0, 0.0, 1.0], np.float32) / math.sqrt(2)  # from +x, 45 deg up
    look = type(look)(**{**look.__dict__, "sun_dir": sun})
    shadow = Lighting(h, 0.02, look).shadow
    assert shadow[60:80, 95:105].mean() < 0.1  # 0.2-0.6 m on the side away from the sun: dark
    assert shadow[120:140, 95:105].mean() > 0.9  # towards the sun: lit
    assert shadow[95:105, 20:40].mean() > 0.9  # beside it: lit
    assert shadow[15:32, 95:105].mean() > 0.9  # past the shadow's 1 m length: lit


def test_sky_is_lighter_at_the_horizon_than_at_the_zenith() -> None:
    from services.sim.photometric import _sky
    look = draw_look(np.random.default_rng(2))
    look = type(look)(**{**look.__dict__, "cloud_cover": 0.0})
    up, level = _sky(look, np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.02]], np.float32))
    assert level.sum() > up.sum()


def test_auto_exposure_brings_a_dark_and_a_bright_scene_to_the_same_level() -> None:
    rng = np.random.default_rng(0)
    flat = Exposure(0.0, (1.0, 1.0, 1.0), 0.0, 0.0, 0.0, 0.0, 0.0)
    scene = rng.uniform(0.2, 1.0, (24, 32, 3)).astype(np.float32)
    dark, bright = finish(0.05 * scene, flat, rng), finish(5.0 * scene, flat, rng)
    assert abs(float(dark.mean()) - float(bright.mean())) < 1.0
    stop_up = finish(scene, Exposure(1.0, (1.0, 1.0, 1.0), 0.0, 0.0, 0.0, 0.0, 0.0), rng)
    assert stop_up.mean() > finish(scene, flat, rng).mean() + 20


def test_exposure_blur_grows_with_speed_and_srgb_round_trips() -> None:
    slow = [draw_exposure(np.random.default_rng(i), 0.0).blur_px for i in range(20)]
    fast = [draw_exposure(np.random.default_rng(i), 1.0).blur_px for i in range(20)]
    assert all(f > s for f, s in zip(fast, slow, strict=True))
    levels = np.arange(256, dtype=np.uint8)
    assert np.array_equal(linear_to_srgb8(srgb_to_linear(levels)), levels)


def test_every_texture_is_normalised_and_has_a_pyramid() -> None:
    for pyramid in textures():
        assert abs(float(pyramid[0].mean())) < 1e-3 and abs(float(pyramid[0].std()) - 1.0) < 1e-3
        assert [p.shape[0] for p in pyramid] == [512, 256, 128, 64, 32, 16]
    assert len(textures()) == 5


def test_every_class_gets_a_colour_and_the_materials_overlap() -> None:
    look = draw_look(np.random.default_rng(5))
    assert look.albedo.shape == (N_CLASSES, 4, 3) and np.all(look.albedo > 0)
    # mud, packed dirt and gravel roads are all browns: closer to each other than to their label colours
    brown = [TerrainClass.MUD, TerrainClass.SMOOTH_ROAD, TerrainClass.ROUGH_ROAD]
    srgb = linear_to_srgb8(look.albedo[brown, 0]).astype(np.float32)
    spread = max(np.abs(a - b).max() for a in srgb for b in srgb)
    labels = np.asarray([COLORS_RGB[c] for c in brown], np.float32)
    assert spread < min(np.abs(a - b).max() for i, a in enumerate(labels) for j, b in enumerate(labels) if i != j)
