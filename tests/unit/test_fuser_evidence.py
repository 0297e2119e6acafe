"""The fuser's evidence store: cached summaries between frames, fading below the floor, following the map."""

from __future__ import annotations

import dataclasses

import numpy as np

from common import layers as L
from common.classes import UNKNOWN
from common.geometry import R_BODY_OPTICAL, GridGeometry, rot_y, translation
from common.kernels import evidence
from common.kernels.semantic import blocks_of, to_cells
from common.messages import GridMap, SemanticImage
from common.settings import AppearanceSettings
from services.fuser.fusion import Evidence


def flat_map(center_x: float = 0.0) -> GridMap:
    g = GridGeometry.centered((center_x, 0.0), (4.0, 4.0), 0.05)
    elev = np.zeros(g.shape, np.float32)
    elev[:5] = np.nan  # a strip of unknown elevation
    return GridMap(stamp_ns=1, frame_id="odom", resolution=0.05, origin=g.origin_xy_m, shape=g.shape,
                   robot_xy=(center_x, 0.0), seq=1, layers={L.ELEVATION: elev})


def image(stamp: int, cls: int) -> SemanticImage:
    K = np.array([[160.0, 0, 160], [0, 160.0, 120], [0, 0, 1]])
    T = translation(-1.0, 0.0, 1.0) @ rot_y(np.radians(30)) @ R_BODY_OPTICAL  # looking along +x, down
    classes = np.full((240, 320), cls, np.uint8)
    return SemanticImage(stamp_ns=stamp, frame_id="camera_front", camera="front", classes=classes, K=K,
                         dist=np.zeros(5), T_odom_camera=T, model="test", tier="sparse", density=0.0,
                         latency_ms=0.0, confidence=np.full((240, 320), 0.8, np.float32))


def test_cached_summary_between_frames_equals_a_fresh_one_and_fades_below_the_floor() -> None:
    a = AppearanceSettings(half_life_s=1.0, min_evidence=0.2)
    ev = Evidence()
    m = flat_map()
    cid, conf = ev.update(m, [image(1, 3)], a, 0.0)
    seen = cid != UNKNOWN
    assert seen.any() and (cid[seen] == 3).all() and np.allclose(conf[seen], 1.0)
    assert (cid[:5] == UNKNOWN).all() and np.isnan(conf[:5]).all()  # unknown elevation gets no class
    ev.update(m, [image(2, 5)], a, 0.5)  # class 5 outweighs the decayed class 3
    for t in (1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0):  # the same images again: nothing new, only decay
        cid, conf = ev.update(m, [image(2, 5)], a, t)
        b = blocks_of(GridGeometry(0.05, m.shape, m.origin))
        fresh = evidence.summarize(ev.values, a.min_evidence)
        expect = to_cells(fresh.class_id, b, m.shape, UNKNOWN)
        expect[np.isnan(m.layers[L.ELEVATION])] = UNKNOWN
        assert np.array_equal(cid, expect)
    # 0.8 at t = 0 and 0.8 at t = 0.5, faded by t = 4: 0.05 + 0.07 < min_evidence = 0.2 everywhere
    assert (cid == UNKNOWN).all() and np.isnan(conf).all()


def test_evidence_follows_the_moving_map() -> None:
    a = AppearanceSettings(half_life_s=100.0, min_evidence=0.01)
    ev = Evidence()
    cid0, _ = ev.update(flat_map(0.0), [image(1, 7)], a, 0.0)
    moved = flat_map(0.5)  # ten cells (five blocks) along x
    cid1, _ = ev.update(moved, [image(1, 7)], a, 0.1)
    # a cell at a fixed odom position keeps its class: index i before is index i - 10 after
    assert np.array_equal(cid1[5:-10] == 7, cid0[15:] == 7)
    assert (cid1[-10:] == UNKNOWN).all()  # cells new to the map have no evidence yet


def test_new_stamp_of_the_same_camera_adds_evidence() -> None:
    a = AppearanceSettings(half_life_s=100.0, min_evidence=0.01)
    ev = Evidence()
    m = flat_map()
    ev.update(m, [image(1, 3)], a, 0.0)
    total_one = evidence.totals(ev.values).sum()
    ev.update(m, [dataclasses.replace(image(1, 3), stamp_ns=2)], a, 0.0)
    assert evidence.totals(ev.values).sum() > 1.9 * total_one
