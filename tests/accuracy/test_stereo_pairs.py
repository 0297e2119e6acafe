"""LiDAR + the cameras' rectified pairs through the mapper's own matcher, against the LiDAR alone on the
same drive (the second course: kerbs, slabs and stairs near the robot).

Figures and the full tables: ``tta eval --pairs`` (docs/accuracy.md, docs/mapper.md "Stereo pairs")."""

from __future__ import annotations

import logging

import pytest

from services.mapper.settings import MapperParams
from tools.evaluation.harness import Run, drive
from tools.evaluation.metrics import same_cells

log = logging.getLogger(__name__)
pytestmark = pytest.mark.slow
NEAR_BINS = 2  # 0-0.5, 0.5-1 m


@pytest.fixture(scope="module")
def runs() -> dict[str, Run]:
    # "vague": a texture filter at 2 grey levels keeps many weak matches, whose deviations differ tenfold
    vague = MapperParams(sgbm_min_texture=2.0)
    return {name: drive(0, 0.0, 20.0, stereo_depth=name != "lidar", stereo_pairs=name != "lidar", course="blocks",
                        params=vague if name == "vague" else None)
            for name in ("lidar", "pairs", "vague")}


def test_pairs_add_cells_and_never_lose_them(runs: dict[str, Run]) -> None:
    """Matches add points; they must not make known cells unknown (a cell of stereo matches whose top band
    held every point once took the mean of none, and half the cells within 1 m were lost)."""
    s = {k: r.summary() for k, r in runs.items()}
    cells = {k: v["cells_compared_per_bin"][:NEAR_BINS] for k, v in s.items()}  # type: ignore[index]
    log.info("near cells compared %s, coverage %s", cells, {k: v["coverage"] for k, v in s.items()})
    for name in ("pairs", "vague"):
        assert all(p >= q for p, q in zip(cells[name], cells["lidar"], strict=True)), (name, cells)
        assert s[name]["coverage"] >= s["lidar"]["coverage"], name  # type: ignore[operator]


def test_pairs_near_field_step_stays_near_the_lidar_alone(runs: dict[str, Run]) -> None:
    """Not yet better than the LiDAR alone on this course over their own cells (docs/accuracy.md): a budget
    against regressions.
    Measured over these 20 s: 1.97 / 2.16 cm against 1.27 / 1.53 (before the matcher's filters, 20 s
    drives read 7.6 cm against 1.3 at 0-0.5 m)."""
    step = {k: runs[k].summary()["mae"]["step_cm"][:NEAR_BINS] for k in ("lidar", "pairs")}  # type: ignore[index]
    log.info("near-field step MAE %s", step)
    assert all(p < 1.8 * q for p, q in zip(step["pairs"], step["lidar"], strict=True)), step


def test_pairs_hold_the_lidar_alone_on_the_cells_both_know(runs: dict[str, Run]) -> None:
    """Where the LiDAR alone also knows a cell, the pairs keep its step and roughness and improve its slope;
    what they lose over their own cells comes from the edge cells only they see (``tta eval``'s same-cells
    rows). Measured over these 20 s, 0-0.5 / 0.5-1 m, LiDAR alone against pairs: step 1.27 / 1.53 against
    1.34 / 1.58 cm, roughness 0.44 / 0.54 against 0.47 / 0.57 cm, slope 1.01 / 1.09 against 0.79 / 0.85 deg;
    the cells only the pairs know read 3.9 / 4.2 cm of step error."""
    s = same_cells(runs["lidar"].accuracy, runs["pairs"].accuracy)
    mae = s["mae"]
    log.info("same cells %s, cells %s", mae, s["cells"])
    for feat, budget in (("step_cm", 1.2), ("roughness_cm", 1.2), ("slope_deg", 1.0)):
        base, pairs = mae["base"][feat][:NEAR_BINS], mae["other"][feat][:NEAR_BINS]  # type: ignore[index]
        assert all(p < budget * b for p, b in zip(pairs, base, strict=True)), (feat, base, pairs)
    # the pairs' own cells include the harder ones only they see
    only, common = mae["other_only"]["step_cm"][:NEAR_BINS], mae["other"]["step_cm"][:NEAR_BINS]  # type: ignore[index]
    assert all(o > c for o, c in zip(only, common, strict=True)), (only, common)
