"""The map against the simplest mapper one could write, on both courses: the plain per-cell
inverse-variance mean of the same points, scored on the same snapshots (``Run.reference``).

Figures and the full tables: ``tta eval --course lanes|blocks`` (docs/accuracy.md)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from services.mapper.settings import MapperParams
from tools.evaluation.harness import Run, drive

log = logging.getLogger(__name__)
pytestmark = pytest.mark.slow
START = {"lanes": 19.0, "blocks": 0.0}
NEAR_BINS = 3  # 0-0.5, 0.5-1, 1-2 m
FEATURES = ("step_cm", "roughness_cm", "slope_deg")


def near(run: Run, which: str = "map") -> dict[str, list[float]]:
    s = run.summary()
    mae = s["mae"] if which == "map" else s["reference"]["mae"]  # type: ignore[index]
    return {f: mae[f][:NEAR_BINS] for f in FEATURES}


@pytest.fixture(scope="module", params=["lanes", "blocks"])
def moving(request: pytest.FixtureRequest) -> Run:
    return drive(0, START[request.param], 25.0, stereo_depth=True, course=request.param)


@pytest.fixture(scope="module", params=["lanes", "blocks"])
def standing(request: pytest.FixtureRequest) -> Run:
    return drive(0, START[request.param], 8.0, stereo_depth=True, course=request.param, speed_mps=0.0)


def test_with_depth_the_map_beats_the_plain_mean_near_the_robot(moving: Run) -> None:
    m, r = near(moving), near(moving, "reference")
    log.info("map %s | plain mean %s", m, r)
    for f in FEATURES:
        pairs = [(a, b) for a, b in zip(m[f], r[f], strict=True) if np.isfinite(a) and np.isfinite(b)]
        assert len(pairs) == NEAR_BINS and all(a < b for a, b in pairs), (f, m[f], r[f])


def test_standing_still_repeated_views_average_down_like_the_plain_mean(standing: Run) -> None:
    """Standing still, every scan sees the same ground: the map must average it down (before the noise-true
    fusion, the top-band reduction and immediate resets made it 5x worse than the plain mean here)."""
    m, r = near(standing), near(standing, "reference")
    log.info("map %s | plain mean %s", m, r)
    for f in FEATURES:
        pairs = [(a, b) for a, b in zip(m[f], r[f], strict=True) if np.isfinite(a) and np.isfinite(b)]
        assert pairs and all(a <= 1.05 * b for a, b in pairs), (f, m[f], r[f])


def test_an_optimistic_noise_model_still_beats_the_plain_mean() -> None:
    """A rig whose noise is three times what the mapper's model says (another sensor, another course)."""
    p = MapperParams(lidar_range_sigma_m=0.01, stereo_disparity_sigma_px=0.05)
    run = drive(0, START["blocks"], 12.0, stereo_depth=True, course="blocks", params=p)
    m, r = near(run), near(run, "reference")
    log.info("optimistic model: map %s | plain mean %s", m, r)
    for f in FEATURES:
        assert all(a < b for a, b in zip(m[f], r[f], strict=True)), (f, m[f], r[f])


def test_near_field_slope_from_the_plane_fit_with_depth(moving: Run) -> None:
    """Below 1 deg within 1 m on both courses, with edge-aware windows. Measured: lanes 0.31 / 0.34, blocks
    0.56 / 0.68 deg (its first 15 s, the kerbs nearest the start: 0.86 / 1.03; centred windows over 40 s:
    2.06 / 2.60, docs/accuracy.md)."""
    slope = moving.summary()["mae"]["slope_deg"][:2]  # type: ignore[index]
    log.info("near-field slope MAE %s deg", slope)
    assert max(slope) < 1.0
