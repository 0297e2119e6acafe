"""Labelling map cells from camera images: occlusion by terrain and obstacles, evidence over time."""

from __future__ import annotations

import numpy as np
import pytest

from common.classes import UNKNOWN
from common.geometry import R_BODY_OPTICAL, GridGeometry, rot_y, translation
from common.kernels.evidence import accumulate, decay_factor, empty, summarize
from common.kernels.occlusion import running_max, visible_from
from common.kernels.semantic import label_cells

GEOM = GridGeometry.centered((2.0, 0.0), (4.0, 2.0), 0.1)


def wall_scene() -> np.ndarray:
    """Flat ground with a 1 m wall across x = 2.0 (cells with 1.95 < x < 2.05)."""
    x, _ = GEOM.cell_centers()
    return np.where(np.isclose(x, 2.0), 1.0, 0.0).astype(np.float32)


def test_points_behind_a_wall_are_hidden() -> None:
    origin = np.array([0.0, 0.0, 0.5])
    pts = np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 1.0], [3.0, 0.0, 0.0], [3.0, 2.5, 0.0]])
    wall = np.c_[np.full(21, 2.0), np.linspace(-1, 1, 21), np.ones(21)]
    vis = visible_from(origin, np.vstack([pts, wall]))[:4]
    # ground before the wall and the wall's top are visible; ground behind it is not;
    # ground off to the side (another azimuth, past the wall's end) is visible
    assert vis.tolist() == [True, True, False, True]


def test_flat_ground_is_all_visible_from_above() -> None:
    x, y = GEOM.cell_centers()
    rng = np.random.default_rng(0)
    pts = np.c_[x.ravel(), y.ravel(), rng.normal(0, 0.005, x.size)]
    assert visible_from(np.array([-1.0, 0.0, 1.0]), pts).all()


def camera(height: float = 0.5) -> np.ndarray:
    """At (0, 0, height) looking along +x, pitched 10 deg down."""
    return translation(0.0, 0.0, height) @ rot_y(np.radians(10)) @ R_BODY_OPTICAL


def test_cells_behind_the_wall_get_no_label() -> None:
    K = np.array([[200.0, 0, 160], [0, 200.0, 120], [0, 0, 1]])
    classes = np.full((240, 320), 8, np.uint8)
    lab = label_cells(wall_scene(), GEOM, classes, None, K, np.zeros(5), camera())
    ix = lambda x: int(GEOM.index_of(np.array([x, 0.0]))[0])  # noqa: E731
    iy0 = int(GEOM.index_of(np.array([0.0, 0.0]))[1])
    assert lab.class_id[ix(2.0), iy0] == 8  # the wall
    assert np.isnan(lab.class_id[ix(3.0), iy0])  # hidden behind it
    assert lab.class_id[ix(1.5), iy0] == 8  # in front of it
    assert lab.confidence[ix(1.5), iy0] == 1.0
    assert np.isnan(lab.class_id[ix(0.0), iy0])  # below the camera: out of the image


def test_cells_behind_the_camera_get_no_label() -> None:
    K = np.array([[200.0, 0, 160], [0, 200.0, 120], [0, 0, 1]])
    flat = np.zeros(GEOM.shape, np.float32)
    pose = translation(3.0, 0.0, 0.5) @ rot_y(np.radians(10)) @ R_BODY_OPTICAL  # at x = 3 looking +x
    lab = label_cells(flat, GEOM, np.full((240, 320), 9, np.uint8), None, K, np.zeros(5), pose)
    x, _ = GEOM.cell_centers()
    assert np.isnan(lab.class_id[x < 3.0]).all()
    assert (lab.class_id[np.isfinite(lab.class_id)] == 9).all() and np.isfinite(lab.class_id).any()


def test_evidence_accumulates_decays_and_picks_the_majority() -> None:
    ev = empty((2, 2))
    cid = np.array([[8, np.nan], [1, 1]], np.float32)
    conf = np.array([[1.0, np.nan], [0.5, 1.0]], np.float32)
    ev = accumulate(ev, cid, conf, 1.0)
    ev = accumulate(ev, np.array([[2, np.nan], [1, 1]], np.float32), np.full((2, 2), 0.5, np.float32), 0.5)
    # cell [0, 0]: class 8 had 1.0, decayed to 0.5, then class 2 got 0.5: a tie goes to the lower id
    assert ev[8, 0, 0] == pytest.approx(0.5) and ev[2, 0, 0] == pytest.approx(0.5)  # class-major
    assert ev[1, 1, 0] == pytest.approx(0.5 * 0.5 + 0.5)
    cls, share = summarize(ev, min_total=1e-3)
    assert cls[1, 1] == 1 and share[1, 1] == pytest.approx(1.0)
    assert cls[0, 0] == 2 and share[0, 0] == pytest.approx(0.5)
    assert cls[0, 1] == UNKNOWN and np.isnan(share[0, 1])  # never seen


def test_decay_half_life() -> None:
    assert decay_factor(2.0, 2.0) == pytest.approx(0.5)
    assert decay_factor(0.0, 2.0) == 1.0 and decay_factor(6.0, 2.0) == pytest.approx(0.125)
    ev = accumulate(empty((1, 1)), np.array([[3.0]], np.float32), np.array([[1.0]], np.float32), 1.0)
    faded = ev * decay_factor(20.0, 2.0)
    assert summarize(faded, min_total=0.05).class_id[0, 0] == UNKNOWN  # faded below the evidence floor


def test_running_max_matches_numpy_accumulate() -> None:
    rng = np.random.default_rng(3)
    for rows in (1, 2, 3, 7, 64, 65):
        t = rng.normal(size=(rows, 5)).astype(np.float32)
        t[rng.random(t.shape) < 0.3] = -np.inf
        assert np.array_equal(running_max(t), np.maximum.accumulate(t, axis=0))


def test_summary_picks_the_largest_class_with_ties_to_the_lower_id() -> None:
    rng = np.random.default_rng(4)
    ev = rng.integers(0, 4, (13, 30, 20)).astype(np.float32)  # many ties
    ev[:, 0, 0] = 0.0
    cls, share = summarize(ev, min_total=1e-3)
    ref = ev.argmax(axis=0)  # numpy's argmax also returns the first maximum
    seen = ev.sum(axis=0) > 0
    assert np.array_equal(cls[seen], ref[seen]) and cls[0, 0] == UNKNOWN
    with np.errstate(invalid="ignore"):
        expected = ev.max(axis=0) / ev.sum(axis=0)
    assert np.allclose(share[seen], expected[seen])
