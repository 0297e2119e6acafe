"""The accuracy metrics of ``tta eval`` on hand-made maps: the published step and the paper's step."""

from __future__ import annotations

import numpy as np
import pytest

from common import layers as L
from common.geometry import GridGeometry
from common.kernels.features import compute_features
from tools.evaluation.metrics import Accuracy
from tools.evaluation.truth import Truth


def test_the_paper_step_and_the_published_step_are_both_scored() -> None:
    g = GridGeometry.centered((0.0, 0.0), (2.0, 2.0), 0.1)  # 20 x 20
    flat = np.zeros(g.shape, np.float32)
    bump = flat.copy()
    bump[10, 10] = 0.1  # one cell 10 cm high, at 0.05 m from the robot
    feats = compute_features(bump, 0.1, step_radius_cells=1)
    truth = Truth(flat, np.zeros(g.shape, np.uint8), compute_features(flat, 0.1, step_radius_cells=1),
                  np.ones(g.shape, np.float32))
    acc = Accuracy()
    acc.add(g, {L.ELEVATION: bump, **feats}, truth, (0.0, 0.0), ())
    s = acc.summary()
    n = np.asarray(s["cells_compared_per_bin"], float)  # type: ignore[arg-type]
    near = n[0]  # cells within 0.5 m of the robot
    # paper's step: the bump and its 4 neighbours read 10 cm; the window step: the bump's 3 x 3 window
    assert s["mae"]["step_4n_cm"][0] == pytest.approx(5 * 10.0 / near, abs=1e-3)  # type: ignore[index]
    assert s["mae"]["step_cm"][0] == pytest.approx(9 * 10.0 / near, abs=1e-3)  # type: ignore[index]


@pytest.mark.parametrize("height", ["0.4", "2"])
def test_eval_refuses_a_mast_height_the_simulator_does_not_model(height: str,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    from tools.evaluation.report import main

    with pytest.raises(SystemExit) as e:
        main(["--sensor-height", height])
    assert e.value.code == 2 and "0.5-1.5 m" in capsys.readouterr().err


def test_agreement_by_class_scores_the_fused_map_and_its_geometry_alone() -> None:
    """Mud that the geometry calls traversable: the fused score (appearance) gets it right, the geometric
    score alone does not; on asphalt both do."""
    from common.classes import TerrainClass

    g = GridGeometry.centered((0.0, 0.0), (2.0, 2.0), 0.1)
    flat = np.zeros(g.shape, np.float32)
    cls = np.full(g.shape, TerrainClass.ASPHALT_ROAD, np.uint8)
    cls[:, :10] = TerrainClass.MUD
    t_true = np.where(cls == TerrainClass.MUD, 0.2, 0.9).astype(np.float32)
    feats = compute_features(flat, 0.1)
    truth = Truth(flat, cls, feats, t_true)
    layers = {L.ELEVATION: flat, **feats, L.T_FUSED: t_true.copy(), L.T_GEOMETRIC: np.full(g.shape, 0.95, np.float32)}
    acc = Accuracy()
    acc.add(g, layers, truth, (0.0, 0.0), ())
    by = acc.summary()["agreement_by_class"]
    assert by["mud"] == {"cells": 200, "fused": 1.0, "geometric": 0.0}  # type: ignore[index]
    assert by["asphalt_road"] == {"cells": 200, "fused": 1.0, "geometric": 1.0}  # type: ignore[index]


def test_same_cells_compares_two_maps_where_both_know_and_counts_what_only_one_knows() -> None:
    """The LiDAR map knows the half y < 0 with a 1 cm step error; the camera map knows every cell, 2 mm off
    where the LiDAR map also knows, 5 cm off on the other half. On the cells both know the camera map is
    ahead; over its own cells it is not, which is what the comparison separates."""
    from tools.evaluation.metrics import BINS_M, same_cells

    g = GridGeometry.centered((0.0, 0.0), (5.0, 5.0), 0.1)  # cell centres on the 0.1 m lattice
    robot = (0.013, 0.027)  # off the lattice: no cell centre on a bin's boundary
    _, y = g.cell_centers()
    half = y < -1e-9

    def truth(shape: tuple[int, int]) -> Truth:
        z = np.zeros(shape, np.float32)
        return Truth(z, np.zeros(shape, np.uint8), compute_features(z, 0.1), np.ones(shape, np.float32))

    def layers(step_err: np.ndarray, known: np.ndarray) -> dict[str, np.ndarray]:
        flat = np.zeros(known.shape, np.float32)
        out = {L.ELEVATION: np.where(known, flat, np.nan).astype(np.float32), **compute_features(flat, 0.1)}
        out[L.STEP_M] = np.where(known, step_err, np.nan).astype(np.float32)
        return out

    lidar, camera = Accuracy(keep_cells=True), Accuracy(keep_cells=True)
    lidar.add(g, layers(np.full(g.shape, 0.01), half), truth(g.shape), robot, ())
    # the same cells from a larger grid moved by whole cells (maps follow the robot)
    moved = GridGeometry.centered((0.3, -0.2), (6.0, 6.0), 0.1)
    xm, ym = moved.cell_centers()
    camera.add(moved, layers(np.where(ym < -1e-9, 0.002, 0.05), np.ones(moved.shape, bool)), truth(moved.shape),
               robot, ())
    s = same_cells(lidar, camera)
    assert s["bins_m"] == list(BINS_M[:4])  # within 2 m
    mae, cells = s["mae"], s["cells"]
    assert mae["base"]["step_cm"] == pytest.approx([1.0, 1.0, 1.0], abs=1e-3)  # type: ignore[index]
    assert mae["other"]["step_cm"] == pytest.approx([0.2, 0.2, 0.2], abs=1e-3)  # type: ignore[index]
    assert mae["other_only"]["step_cm"] == pytest.approx([5.0, 5.0, 5.0], abs=1e-3)  # type: ignore[index]
    x, y = g.cell_centers()
    r = np.hypot(x - robot[0], y - robot[1])
    for i in range(3):
        in_bin = (r >= BINS_M[i]) & (r < BINS_M[i + 1])
        assert cells["common"][i] == np.count_nonzero(in_bin & half)  # type: ignore[index]
        assert cells["other_only"][i] == np.count_nonzero(in_bin & ~half)  # type: ignore[index]
        assert cells["base_only"][i] == 0  # type: ignore[index]
    with pytest.raises(ValueError, match="snapshots"):
        same_cells(lidar, Accuracy(keep_cells=True))
