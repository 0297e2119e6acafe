"""Accuracy on the simulator's course against ground truth, with error budgets the current code meets
with margin (full tables: `tta eval`, recorded in docs/accuracy.md)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from common import layers as L
from common.settings import Tunables
from services.sim.world import default_world
from tools.evaluation.harness import Run, Snapshot, drive
from tools.evaluation.truth import truth_on
from tools.reference_maps import mean_map

log = logging.getLogger(__name__)
pytestmark = pytest.mark.slow
WORLD = default_world(0)
PATCH = {p.name: p for p in WORLD.patches()}


@pytest.fixture(scope="module")
def lidar_run() -> Run:
    """Up the east leg and along the north lane: towards and over the ramp edge and the stair step, past
    the hole."""
    return drive(seed=0, start_s_m=19.0, duration_s=30.0, stereo_depth=False, keep_points=True)


@pytest.fixture(scope="module")
def stereo_run() -> Run:
    return drive(seed=0, start_s_m=23.0, duration_s=12.0, stereo_depth=True)


def edge_cells(s: Snapshot, name: str) -> np.ndarray:
    """Cells of the patch where the true step reaches half the nominal height (the edge itself)."""
    p = PATCH[name]
    truth = truth_on(s.geom, WORLD, s.t_s, Tunables())
    x, y = s.geom.cell_centers()
    inside = (x >= p.rect.x0) & (x < p.rect.x1) & (y >= p.rect.y0 + 0.3) & (y < p.rect.y1 - 0.3)
    return inside & (truth.features[L.STEP_M] > 0.5 * p.step_m)


def approach(run: Run, name: str) -> Snapshot:
    """The snapshot taken as the robot drives towards the patch's edge from 0.5-3 m away."""
    p = PATCH[name]
    edge_x = p.rect.x1 - 1.2  # the edge lies 1.2 m into the patch along the lane (driven -x)
    near = [s for s in run.snapshots if 0.5 <= s.robot_xy[0] - edge_x <= 3.0]
    assert near, f"the drive never approached {name}"
    return max(near, key=lambda s: int((edge_cells(s, name) & np.isfinite(s.layers[L.STEP_M])).sum()))


def edge_reading(s: Snapshot, name: str, layer: np.ndarray | None = None) -> float:
    """Median over the lane's rows of the highest step within 15 cm of the true edge line.

    Range noise along near-horizontal beams spreads the riser's returns over a few centimetres in x,
    so the mapped edge may sit a cell or two from the true one; its height is what matters here.
    """
    p = PATCH[name]
    step = s.layers[L.STEP_M] if layer is None else layer
    x, y = s.geom.cell_centers()
    edge = edge_cells(s, name)
    edge_x = float(np.median(x[edge]))
    band = (np.abs(x - edge_x) <= 0.15) & (y >= p.rect.y0 + 0.3) & (y < p.rect.y1 - 0.3)
    rows = [np.nanmax(np.where(band[:, j], step[:, j], np.nan)) for j in range(s.geom.shape[1])
            if band[:, j].any() and np.isfinite(step[band[:, j], j]).sum() >= 3]
    assert len(rows) >= 10, f"too few rows of {name} mapped"
    return float(np.median(rows))


@pytest.mark.parametrize("name", ["stair_step_15cm", "ramp_edge_10cm"])
def test_edges_survive_the_noise(lidar_run: Run, name: str) -> None:
    measured = edge_reading(approach(lidar_run, name), name)
    log.info("%s: edge reads %.1f cm of %.1f cm", name, 100 * measured, 100 * PATCH[name].step_m)
    assert measured >= 0.8 * PATCH[name].step_m


def test_a_plain_mean_smears_the_stair_edge(lidar_run: Run) -> None:
    """The baseline the probabilistic map is measured against: the per-cell mean of every point."""
    from common.kernels.features import step_window_m

    s = approach(lidar_run, "stair_step_15cm")
    plain = step_window_m(mean_map(np.concatenate(lidar_run.points), s.geom), 1)  # the map's own step kernel
    smeared = edge_reading(s, "stair_step_15cm", plain)
    log.info("plain mean of all points: the 15 cm edge reads %.1f cm", 100 * smeared)
    assert edge_reading(s, "stair_step_15cm") > 1.5 * smeared  # the map keeps what the mean smears


def test_the_hole_is_visibly_negative(lidar_run: Run) -> None:
    p = PATCH["hole"]
    best = None
    for s in lidar_run.snapshots:
        x, y = s.geom.cell_centers()
        inside = (x >= p.rect.x0) & (x < p.rect.x1) & (y >= p.rect.y0) & (y < p.rect.y1)
        known = inside & np.isfinite(s.layers[L.ELEVATION])
        if known.sum() >= 3:
            low = float(np.min(s.layers[L.ELEVATION][known]))
            best = low if best is None else min(best, low)
    assert best is not None, "the hole was never seen"
    log.info("hole: lowest mapped height %.2f m (true depth %.2f m)", best, p.step_m)
    assert best < -0.1


BUDGET_NEAR = {"step_cm": 3.0, "roughness_cm": 1.5, "slope_deg": 8.0}  # 0-2 m, measured ~1 / 0.4 / 4


@pytest.mark.parametrize("run_name", ["lidar_run", "stereo_run"])
def test_feature_errors_near_the_robot_within_budget(run_name: str, request: pytest.FixtureRequest) -> None:
    summary = request.getfixturevalue(run_name).accuracy.summary()
    log.info("%s: %s", run_name, summary["mae"])
    for feat, budget in BUDGET_NEAR.items():
        near = summary["mae"][feat][:3]  # 0-0.5, 0.5-1, 1-2 m
        assert all(np.isfinite(near)) and max(near) < budget, (feat, near)
    assert summary["coverage"] > 0.5
    assert summary["traversability_agreement"] > 0.85


def test_stereo_fills_the_near_field(lidar_run: Run, stereo_run: Run) -> None:
    a, b = lidar_run.accuracy.summary(), stereo_run.accuracy.summary()
    # per snapshot, the cameras see the ground right around the robot that the LiDAR's lowest beam misses
    share_a = a["cells_compared_per_bin"][0] / lidar_run.accuracy.snapshots
    share_b = b["cells_compared_per_bin"][0] / stereo_run.accuracy.snapshots
    log.info("near-field cells per snapshot: lidar %.0f, lidar+stereo %.0f", share_a, share_b)
    assert share_b > share_a




def test_every_snapshot_is_also_scored_for_the_plain_mean_on_the_same_cells(lidar_run: Run) -> None:
    """The reference row of tta eval: the plain per-cell inverse-variance mean of the same points, scored on
    the same snapshots; it knows the cells the points fell in, a superset of what the map keeps."""
    m, ref = lidar_run.accuracy.summary(), lidar_run.reference.summary()
    log.info("near-field MAE, map: %s; plain mean: %s", m["mae"], ref["mae"])
    assert ref["snapshots"] == m["snapshots"] > 20
    for feat in ("step_cm", "roughness_cm", "slope_deg"):
        assert all(np.isfinite(ref["mae"][feat][:3]))
    assert ref["coverage"] >= m["coverage"] - 0.02  # no clearing, no gating: it keeps every cell it saw
