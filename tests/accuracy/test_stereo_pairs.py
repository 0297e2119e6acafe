"""LiDAR + the cameras' rectified pairs through the mapper's own matcher, against the LiDAR alone on the
same drive (the second course: kerbs, slabs and stairs near the robot).

Figures and the full tables: ``tta eval --pairs`` (docs/accuracy.md, docs/mapper.md "Stereo pairs")."""

from __future__ import annotations

import logging

import pytest

from services.mapper.settings import MapperParams
from tools.evaluation.harness import Run, drive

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
    """Not yet better than the LiDAR alone on this course (docs/accuracy.md): a budget against regressions.
    Measured over these 20 s: 1.95 / 2.15 cm against 1.27 / 1.53 (before the matcher's filters, 20 s
    drives read 7.6 cm against 1.3 at 0-0.5 m)."""
    step = {k: runs[k].summary()["mae"]["step_cm"][:NEAR_BINS] for k in ("lidar", "pairs")}  # type: ignore[index]
    log.info("near-field step MAE %s", step)
    assert all(p < 1.8 * q for p, q in zip(step["pairs"], step["lidar"], strict=True)), step
