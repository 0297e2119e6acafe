"""Edges, holes and slopes on the second course (kerbs of 5-25 cm approached straight and at 45 deg,
stairs, two holes, slopes of 10-30 deg), read as the robot approaches them, one full lap.

An edge reads along its line: the median, over the cells where the true ``step_m`` is at least half the
edge's height, of the map's largest ``step_m`` within one cell (an edge placed one cell off still counts;
one softened or missed along its length does not). The 95th percentile of ``step_m`` over the whole patch
is logged beside it (it depends on how much of the patch the edge covers: 7 % here). A hole reads the
median height of the ring around it minus its lowest mapped cell. Each is the median over the snapshots
taken 0.5-3 m from the patch. Full tables: docs/accuracy.md."""

from __future__ import annotations

import logging
import multiprocessing as mp

import cv2
import numpy as np
import pytest

from common import layers as L
from common.gridmap import geometry_of
from common.messages import GridMap
from common.settings import Tunables
from services.mapper.settings import MapperParams
from services.sim.course import Patch
from services.sim.rig import Rig
from services.sim.world import make_world
from tools.evaluation import harness
from tools.evaluation.truth import Truth, truth_on

log = logging.getLogger(__name__)
pytestmark = pytest.mark.slow
WORLD = make_world("blocks", 0)
PATCHES = {p.name: p for p in WORLD.patches()}
LAP_S = 153.0  # 76.6 m at 0.5 m/s


def _reading(fused: GridMap, p: Patch, truth: Truth) -> dict[str, float]:
    g = geometry_of(fused)
    x, y = g.cell_centers()
    r = p.rect
    inside = (x >= r.x0) & (x < r.x1) & (y >= r.y0) & (y < r.y1)
    if p.feature == "hole":
        e = fused.layers[L.ELEVATION]
        ring = (x >= r.x0 - 0.3) & (x < r.x1 + 0.3) & (y >= r.y0 - 0.3) & (y < r.y1 + 0.3) & ~inside
        k, ring = inside & np.isfinite(e), ring & np.isfinite(e)
        return {"reading": float(np.median(e[ring]) - np.min(e[k]))} if k.sum() >= 3 and ring.sum() >= 10 else {}
    if p.feature == "edge":
        s = fused.layers[L.STEP_M]
        k = inside & np.isfinite(s)
        if k.sum() < 0.5 * inside.sum():
            return {}
        line = inside & (truth.features[L.STEP_M] >= 0.5 * p.step_m)
        near = cv2.dilate(np.nan_to_num(s, nan=0.0).astype(np.float32), np.ones((3, 3), np.uint8))
        return {"reading": float(np.median(near[line])), "p95": float(np.percentile(s[k], 95))}
    v = fused.layers[L.SLOPE_DEG]
    k = inside & np.isfinite(v)
    return {"reading": float(np.median(v[k]))} if k.sum() >= 0.5 * inside.sum() else {}


def lap(stereo: bool) -> dict[str, float]:
    """One lap; per patch the median reading over the snapshots 0.5-3 m from it (an edge's p95 reading
    under ``<name>/p95``)."""
    seen: dict[str, list[float]] = {}
    score = harness._score

    def spy(fused: GridMap, rig: Rig, t: Tunables, prm: MapperParams, t_s: float, *args: object) -> None:
        score(fused, rig, t, prm, t_s, *args)  # type: ignore[arg-type]
        rx, ry = fused.robot_xy
        truth: Truth | None = None
        for p in PATCHES.values():
            r = p.rect
            if 0.5 <= float(np.hypot(max(r.x0 - rx, 0, rx - r.x1), max(r.y0 - ry, 0, ry - r.y1))) <= 3.0:
                truth = truth or truth_on(geometry_of(fused), rig.world, t_s, t, prm)
                for key, value in _reading(fused, p, truth).items():
                    seen.setdefault(p.name if key == "reading" else f"{p.name}/{key}", []).append(value)

    harness._score = spy  # type: ignore[assignment]
    try:
        harness.drive(0, 0.0, LAP_S, stereo_depth=stereo, course="blocks")
    finally:
        harness._score = score  # type: ignore[assignment]
    return {n: float(np.median(v)) for n, v in seen.items() if v}


@pytest.fixture(scope="module")
def laps() -> dict[bool, dict[str, float]]:
    with mp.get_context("spawn").Pool(2) as pool:  # the two laps side by side on two cores
        return dict(zip((False, True), pool.map(lap, [False, True]), strict=True))


def nominal(p: Patch) -> float:
    return p.slope_deg if p.feature == "none" and p.slope_deg else p.step_m


@pytest.mark.parametrize("name", sorted(n for n, p in PATCHES.items() if p.feature in ("edge", "hole", "none")
                                        and (p.feature != "none" or p.slope_deg >= 10)))
def test_lidar_and_depth_read_every_edge_hole_and_slope(laps: dict[bool, dict[str, float]], name: str) -> None:
    p = PATCHES[name]
    got, want = laps[True].get(name), nominal(p)
    log.info("%s: LiDAR %s, LiDAR + depth %s of %s (p95 over the patch: %s, %s)", name, laps[False].get(name), got,
             want, laps[False].get(name + "/p95"), laps[True].get(name + "/p95"))
    assert got is not None, f"{name} was never read from 0.5-3 m"
    if p.feature == "none":  # a slope: within 3 deg
        assert abs(got - want) <= 3.0
    elif p.feature == "hole":  # its depth within 30 %
        assert abs(got - want) <= 0.3 * want
    else:  # an edge: at least 80 % of its height (measured: 94-105 %)
        assert got >= 0.8 * want


#: What the LiDAR alone does not read (measured, docs/accuracy.md): the 20 cm straight kerb (59 %: the
#: ground in front of it stays inside the LiDAR's 3 m blind ring as the robot comes off the slab before
#: it), the holes (28-37 %: from a mast at 0.8 m their floor is out of sight).
LIDAR_SHORT = {"kerb_20cm_0deg", "hole_1_27cm", "hole_2_34cm"}


@pytest.mark.parametrize("name", sorted(n for n, p in PATCHES.items() if p.feature == "edge" and n not in LIDAR_SHORT))
def test_the_lidar_alone_reads_the_other_edges(laps: dict[bool, dict[str, float]], name: str) -> None:
    got = laps[False].get(name)
    assert got is not None and got >= 0.8 * PATCHES[name].step_m, (name, got)
