"""Accuracy of maps against ground truth: per-range feature errors, coverage, traversability agreement,
per-patch feature estimates (the paper's Tables 7 and 8)."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from common import layers as L
from common.classes import N_CLASSES, NAMES
from common.geometry import GridGeometry
from common.kernels.features import step_m
from services.sim.course import Patch
from tools.evaluation.truth import Truth

#: Range bins from the robot [m] (the paper's Table 7).
BINS_M: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0, 5.0)
#: Feature layer -> (display name, unit factor to the table's unit).
FEATURES = {L.STEP_M: ("step_cm", 100.0), L.ROUGHNESS_M: ("roughness_cm", 100.0), L.SLOPE_DEG: ("slope_deg", 1.0)}
#: The paper's step (largest difference to the 4-neighbours), from the elevation of map and truth alike,
#: next to the published ``step_m`` (highest minus lowest in the step window), which is another quantity.
PAPER_STEP = "step_4n_cm"
#: Cells within this range [m] of the robot are kept per snapshot (``Accuracy(keep_cells=True)``) so that
#: two maps of the same drive can be compared on the cells both know (:func:`same_cells`).
SAME_CELLS_WITHIN_M = 2.0


@dataclass(frozen=True)
class CellErrors:
    """One snapshot's scored cells within :data:`SAME_CELLS_WITHIN_M`: world cell keys, range bin, and
    ``|map - truth|`` per feature in the table's unit."""

    key: NDArray[np.int64]
    bin: NDArray[np.int64]
    err: dict[str, NDArray[np.float32]]


def _cell_keys(x: NDArray[np.float64], y: NDArray[np.float64], res: float) -> NDArray[np.int64]:
    """A key per cell centre that is the same in any map of the same resolution (cell centres lie on the
    lattice ``k * res``): ``ix * 2^32 + iy`` with ``ix, iy`` the lattice indices."""
    ix, iy = np.rint(x / res).astype(np.int64), np.rint(y / res).astype(np.int64)
    return np.asarray(ix * (1 << 32) + iy, np.int64)


@dataclass
class Accuracy:
    """Running sums over snapshots."""

    abs_err: dict[str, NDArray[np.float64]] = field(default_factory=lambda: {
        n: np.zeros(len(BINS_M) - 1) for n in [*(name for name, _ in FEATURES.values()), PAPER_STEP]})
    count_4n: NDArray[np.float64] = field(default_factory=lambda: np.zeros(len(BINS_M) - 1))
    count: NDArray[np.float64] = field(default_factory=lambda: np.zeros(len(BINS_M) - 1))
    snapshots: int = 0
    covered: int = 0
    coverable: int = 0
    agree: int = 0
    compared: int = 0
    overconfident: int = 0
    #: per true class: cells compared, and how many the fused / the geometric score put on the truth's side
    class_cells: NDArray[np.int64] = field(default_factory=lambda: np.zeros(N_CLASSES, np.int64))
    class_agree_fused: NDArray[np.int64] = field(default_factory=lambda: np.zeros(N_CLASSES, np.int64))
    class_agree_geometric: NDArray[np.int64] = field(default_factory=lambda: np.zeros(N_CLASSES, np.int64))
    patches: dict[str, list[dict[str, float]]] = field(default_factory=lambda: defaultdict(list))
    keep_cells: bool = False
    cells: list[CellErrors] = field(default_factory=list)

    def add(self, geom: GridGeometry, layers: dict[str, NDArray[np.float32]], truth: Truth,
            robot_xy: tuple[float, float], patches: tuple[Patch, ...]) -> None:
        """One snapshot of a map (elevation features, and ``t_fused`` when present)."""
        self.snapshots += 1
        x, y = geom.cell_centers()
        r = np.hypot(x - robot_xy[0], y - robot_xy[1])
        known = np.isfinite(layers[L.ELEVATION])
        step4_map, step4_true = step_m(layers[L.ELEVATION]), step_m(truth.elevation)
        scored = np.all([np.isfinite(layers[k]) & np.isfinite(truth.features[k]) for k in FEATURES], 0)
        for i in range(len(BINS_M) - 1):
            in_bin = (r >= BINS_M[i]) & (r < BINS_M[i + 1])
            both = in_bin & scored
            self.count[i] += both.sum()
            for k, (name, unit) in FEATURES.items():
                self.abs_err[name][i] += unit * np.abs(layers[k][both] - truth.features[k][both]).sum()
            both4 = both & np.isfinite(step4_map) & np.isfinite(step4_true)
            self.count_4n[i] += both4.sum()
            self.abs_err[PAPER_STEP][i] += 100.0 * np.abs(step4_map[both4] - step4_true[both4]).sum()
        if self.keep_cells:
            self._keep(geom, x, y, r, scored, layers, truth)
        near = r < BINS_M[-1]
        self.coverable += int(near.sum())
        self.covered += int((near & known).sum())
        if L.T_FUSED in layers:
            both = np.isfinite(layers[L.T_FUSED]) & np.isfinite(truth.t_fused) & near
            self.compared += int(both.sum())
            mapped_ok, true_ok = layers[L.T_FUSED][both] > 0.5, truth.t_fused[both] > 0.5
            self.agree += int((mapped_ok == true_ok).sum())
            self.overconfident += int((mapped_ok & ~true_ok).sum())
            if L.T_GEOMETRIC in layers:
                both &= np.isfinite(layers[L.T_GEOMETRIC])
                cls = truth.class_id[both].astype(np.int64)
                true_ok = truth.t_fused[both] > 0.5
                keep = cls < N_CLASSES
                cls, true_ok = cls[keep], true_ok[keep]
                fused_ok = (layers[L.T_FUSED][both] > 0.5)[keep]
                geom_ok = (layers[L.T_GEOMETRIC][both] > 0.5)[keep]
                self.class_cells += np.bincount(cls, minlength=N_CLASSES)
                self.class_agree_fused += np.bincount(cls, weights=fused_ok == true_ok,
                                                      minlength=N_CLASSES).astype(np.int64)
                self.class_agree_geometric += np.bincount(cls, weights=geom_ok == true_ok,
                                                          minlength=N_CLASSES).astype(np.int64)
        for p in patches:
            self._patch(p, x, y, layers, truth)

    def _keep(self, geom: GridGeometry, x: NDArray[np.float64], y: NDArray[np.float64], r: NDArray[np.float64],
              scored: NDArray[np.bool_], layers: dict[str, NDArray[np.float32]], truth: Truth) -> None:
        sel = (r < SAME_CELLS_WITHIN_M) & scored
        self.cells.append(CellErrors(
            _cell_keys(x[sel], y[sel], geom.resolution_m), np.searchsorted(BINS_M, r[sel], side="right") - 1,
            {name: (unit * np.abs(layers[k][sel] - truth.features[k][sel])).astype(np.float32)
             for k, (name, unit) in FEATURES.items()}))

    def _patch(self, p: Patch, x: NDArray[np.float64], y: NDArray[np.float64], layers: dict[str, NDArray[np.float32]],
               truth: Truth) -> None:
        inside = (x >= p.rect.x0) & (x < p.rect.x1) & (y >= p.rect.y0) & (y < p.rect.y1)
        known = inside & np.isfinite(layers[L.STEP_M]) & np.isfinite(layers[L.ROUGHNESS_M])
        if inside.sum() == 0 or known.sum() < 0.5 * inside.sum():
            return
        self.patches[p.name].append({
            "step_cm": 100 * float(np.percentile(layers[L.STEP_M][known], 95)),
            "roughness_cm": 100 * float(np.median(layers[L.ROUGHNESS_M][known])),
            "slope_deg": float(np.median(layers[L.SLOPE_DEG][known & np.isfinite(layers[L.SLOPE_DEG])])),
            "true_step_cm": 100 * float(np.percentile(truth.features[L.STEP_M][known], 95)),
            "true_roughness_cm": 100 * float(np.median(truth.features[L.ROUGHNESS_M][known])),
            "true_slope_deg": float(np.median(truth.features[L.SLOPE_DEG][known])),
        })

    def summary(self) -> dict[str, object]:
        """MAE per feature and range bin, coverage, agreement, per-patch medians over snapshots."""
        with np.errstate(invalid="ignore", divide="ignore"):
            mae = {name: (self.abs_err[name] / (self.count_4n if name == PAPER_STEP else self.count)).round(3).tolist()
                   for name in self.abs_err}
        return {
            "bins_m": list(BINS_M),
            "mae": mae,
            "cells_compared_per_bin": self.count.astype(int).tolist(),
            "snapshots": self.snapshots,
            "coverage": self.covered / max(self.coverable, 1),
            "traversability_agreement": self.agree / max(self.compared, 1) if self.compared else None,
            # cells the map calls traversable (t_fused > 0.5) where the truth does not, of those compared
            "overconfident": self.overconfident / max(self.compared, 1) if self.compared else None,
            # per true class: agreement of the fused score and of the geometric score alone with the truth
            "agreement_by_class": {NAMES[c]: {"cells": int(self.class_cells[c]),
                                              "fused": round(float(self.class_agree_fused[c] / self.class_cells[c]), 4),
                                              "geometric": round(float(self.class_agree_geometric[c]
                                                                       / self.class_cells[c]), 4)}
                                   for c in range(N_CLASSES) if self.class_cells[c]},
            "patches": {name: {k: round(float(np.median([s[k] for s in snaps])), 3) for k in snaps[0]}
                        for name, snaps in self.patches.items()},
        }


def same_cells(base: Accuracy, other: Accuracy) -> dict[str, object]:
    """Two maps of the same drive (the same snapshots, both kept with ``keep_cells``), compared on the
    cells both know within :data:`SAME_CELLS_WITHIN_M`, per range bin: MAE of each, and the cells only
    ``other`` knows (how many, and its MAE there). A map that knows more cells (a camera filling what the
    LiDAR cannot see) is otherwise scored over harder cells than the one it is compared with.

    :raises ValueError: when either kept no cells or they hold different numbers of snapshots.
    """
    if not base.cells or len(base.cells) != len(other.cells):
        raise ValueError(f"snapshots kept: {len(base.cells)} and {len(other.cells)}; expected the same, > 0")
    nb = int(np.searchsorted(BINS_M, SAME_CELLS_WITHIN_M))
    names = [name for name, _ in FEATURES.values()]
    tot = {part: {n: np.zeros(nb) for n in names} for part in ("base", "other", "other_only")}
    count = {part: np.zeros(nb) for part in ("common", "other_only", "base_only")}
    for a, b in zip(base.cells, other.cells, strict=True):
        _, ia, ib = np.intersect1d(a.key, b.key, assume_unique=True, return_indices=True)
        only_b = np.setdiff1d(np.arange(len(b.key)), ib, assume_unique=True)
        common = np.bincount(a.bin[ia], minlength=nb)[:nb]
        count["common"] += common
        count["other_only"] += np.bincount(b.bin[only_b], minlength=nb)[:nb]
        count["base_only"] += np.bincount(a.bin, minlength=nb)[:nb] - common
        for n in names:
            tot["base"][n] += np.bincount(a.bin[ia], weights=a.err[n][ia], minlength=nb)[:nb]
            tot["other"][n] += np.bincount(a.bin[ia], weights=b.err[n][ib], minlength=nb)[:nb]
            tot["other_only"][n] += np.bincount(b.bin[only_b], weights=b.err[n][only_b], minlength=nb)[:nb]
    with np.errstate(invalid="ignore", divide="ignore"):
        mae = {part: {n: (v / count["common" if part != "other_only" else "other_only"]).round(3).tolist()
                      for n, v in per.items()} for part, per in tot.items()}
    return {"bins_m": list(BINS_M[:nb + 1]), "cells": {k: v.astype(int).tolist() for k, v in count.items()},
            "mae": mae}
