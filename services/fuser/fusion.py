"""The fuser's one implementation of its step: an elevation map and semantic images in, the fused
GridMap out.

:class:`Fusion` keeps the latest semantic image of every camera and the per-cell class evidence
(:class:`Evidence`), and computes T_g, T_a and T_f (:func:`score_layers`) with the tunables it is
given. No I/O and no clock of its own (the caller passes the time): the fuser service, the accuracy
harness and the benchmarks all run this code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common import layers as L
from common.classes import N_CLASSES, UNKNOWN
from common.errors import GeometryMismatch, InvalidInput
from common.geometry import GridGeometry, check_rigid, shifted
from common.gridmap import geometry_of
from common.kernels import evidence
from common.kernels.semantic import block_top, blocks_of, hits, surface, to_cells
from common.kernels.traversability import appearance_score, feature_upper_bounds, fuse, geometric_score
from common.messages import GridMap, SemanticImage
from common.settings import AppearanceSettings, Tunables

#: Largest |coordinate| of a map origin [m]: float32 cell centres keep centimetres up to here.
MAX_COORD_M = 1e6
#: Layers an elevation map must carry for the fuser to score it.
REQUIRED_LAYERS = (L.ELEVATION, L.SLOPE_DEG, L.STEP_M, L.ROUGHNESS_M)

@dataclass(frozen=True)
class Seen:
    """A semantic image with its arrival time [s, monotonic]."""

    msg: SemanticImage
    t_recv: float


#: class_id layer value per uint8 class id: the id itself, NaN for UNKNOWN (255) and other non-classes.
_ID_LAYER = np.full(256, np.nan, np.float32)
_ID_LAYER[:N_CLASSES] = np.arange(N_CLASSES)


def score_layers(elev: GridMap, class_id: np.ndarray, class_conf: np.ndarray, t: Tunables,
                 cameras_fresh: bool) -> dict[str, np.ndarray]:
    """T_g from the features (and ``t_geometric_lower`` from the features at the 95 % bound of each cell's
    height noise), T_a from the classes, T_f by the fusion mode (geometry alone without cameras).

    ``class_id`` is uint8 per cell (``UNKNOWN`` = 255 where no class is known), ``class_conf`` float32.
    """
    ly = elev.layers
    g = geometric_score(ly[L.SLOPE_DEG], ly[L.STEP_M], ly[L.ROUGHNESS_M], t.traversability)
    if L.VARIANCE in ly:
        b = feature_upper_bounds(ly[L.SLOPE_DEG], ly[L.STEP_M], ly[L.ROUGHNESS_M], ly[L.VARIANCE], elev.resolution)
        t_lower = geometric_score(b.slope_deg, b.step_m, b.roughness_m, t.traversability).t_geometric
    else:
        t_lower = np.full(elev.shape, np.nan, np.float32)
    if cameras_fresh:
        t_a = appearance_score(class_id, t.class_score_table())
    else:
        t_a = np.full(elev.shape, np.nan, np.float32)
    f = t.fusion
    t_g = t_lower if f.geometry == "lower_bound" else g.t_geometric
    t_f = fuse(t_g, t_a, f.mode, f.w_geometric, f.w_appearance)
    return {L.T_SLOPE: g.t_slope, L.T_STEP: g.t_step, L.T_ROUGHNESS: g.t_roughness,
            L.T_GEOMETRIC: g.t_geometric, L.T_GEOMETRIC_LOWER: t_lower, L.CLASS_ID: _ID_LAYER.take(class_id),
            L.CLASS_CONFIDENCE: class_conf,
            L.T_APPEARANCE: t_a, L.T_FUSED: t_f}


class Evidence:
    """Per-cell class evidence that follows the map as it moves and fades with a half-life.

    Evidence lives on 2 x 2 blocks of the map (0.1 m at 0.05 m cells): a class needs no finer grid, and
    projecting a quarter of the cells keeps fusion fast. A uniform decay changes neither the winning
    class nor its share, so the per-block summary is recomputed only when frames were added or the map
    moved; between those, only the totals fade (which matters against ``min_evidence``).
    """

    def __init__(self) -> None:
        self.grid: GridGeometry | None = None
        self.values = evidence.empty((1, 1))
        self.t_s: float | None = None
        self.seen_stamps: dict[str, int] = {}
        self._leaders: tuple[NDArray[np.uint8], NDArray[np.float32]] | None = None
        self._total = np.zeros((1, 1), np.float32)

    def align(self, geom: GridGeometry) -> None:
        """Follow the map: shift by whole blocks, or start over on a different grid."""
        if self.grid is not None and self.grid.shape == geom.shape and self.grid.resolution_m == geom.resolution_m:
            dx, dy = self.grid.shift_cells(geom)
            if (dx, dy) != (0, 0):
                moved = shifted(self.values.transpose(1, 2, 0), dx, dy, 0.0)
                self.values = np.ascontiguousarray(moved.transpose(2, 0, 1))
                self._leaders = None
        else:
            self.values = evidence.empty(geom.shape)
            self._leaders = None
        self.grid = geom

    def update(self, elev: GridMap, semantics: list[SemanticImage], a: AppearanceSettings,
               now_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Decay, add the frames not added before, and return (class_id uint8, class_confidence) per cell.

        Cells of unknown elevation, and cells with too little evidence, get ``UNKNOWN`` / NaN.
        """
        b = blocks_of(geometry_of(elev))
        self.align(b.geom)
        factor = np.float32(1.0 if self.t_s is None else evidence.decay_factor(now_s - self.t_s, a.half_life_s))
        self.t_s = now_s
        new = [s for s in semantics if self.seen_stamps.get(s.camera) != s.stamp_ns]
        self.values *= factor
        if new:
            surf = surface(block_top(elev.layers[L.ELEVATION], b), b.geom)
            for s in new:
                evidence.add(self.values, *hits(surf, s.classes, s.confidence, s.K, s.dist, s.T_odom_camera))
                self.seen_stamps[s.camera] = s.stamp_ns
            self._leaders = None
        if self._leaders is None:
            self._total = evidence.totals(self.values)
            self._leaders = evidence.leaders(self.values, self._total)
        else:
            self._total *= factor
        best, share = self._leaders
        summary = evidence.mask_weak(best, share, self._total, a.min_evidence)
        cid = to_cells(summary.class_id, b, elev.shape, UNKNOWN)
        conf = to_cells(summary.confidence, b, elev.shape)
        unknown = np.isnan(elev.layers[L.ELEVATION])
        cid[unknown] = UNKNOWN
        conf[unknown] = np.nan
        return cid, conf


def check_elevation(m: GridMap) -> GridMap:
    """``m`` if the fuser can score it: every layer of :data:`REQUIRED_LAYERS`, a finite grid of at least
    3 x 3 cells (one 2 x 2 evidence block). :raises InvalidInput: naming what is wrong."""
    missing = [n for n in REQUIRED_LAYERS if n not in m.layers]
    if missing:
        raise InvalidInput("layers", f"elevation map lacks layers {missing}", "missing_layers")
    if min(m.shape) < 3 or not all(math.isfinite(v) and abs(v) < MAX_COORD_M for v in m.origin):
        raise InvalidInput("shape", f"grid {m.shape} at origin {m.origin}: need >= 3 x 3 cells near odom", "geometry")
    try:
        blocks_of(geometry_of(m))
    except GeometryMismatch as e:
        raise InvalidInput("geometry", str(e), "geometry") from None
    return m


class Fusion:
    """Latest semantic image per camera, class evidence on the map, and the fused map."""

    def __init__(self, stale_after_s: float) -> None:
        self.stale_after_s = stale_after_s
        self.semantics: dict[str, Seen] = {}
        self.evidence = Evidence()
        self.seq = 0

    def add_semantic(self, s: SemanticImage, t_recv_s: float) -> None:
        """Keep ``s`` as its camera's latest image. :raises InvalidInput: a camera pose that is not rigid."""
        check_rigid(s.T_odom_camera, "T_odom_camera")
        self.semantics[s.camera] = Seen(s, t_recv_s)

    def forget(self, camera: str) -> None:
        """Drop what is kept for a camera that has gone (its latest image, the stamp last added)."""
        self.semantics.pop(camera, None)
        self.evidence.seen_stamps.pop(camera, None)

    def fresh_semantics(self, now_s: float) -> list[SemanticImage]:
        """The cameras' latest images that arrived within ``stale_after_s``, oldest stamp first."""
        live = [s for s in self.semantics.values() if now_s - s.t_recv <= self.stale_after_s]
        return [s.msg for s in sorted(live, key=lambda s: s.msg.stamp_ns)]

    def fuse(self, elev: GridMap, t: Tunables, now_s: float) -> GridMap:
        """The fused map of ``elev`` with the fresh semantic images (geometry alone without any)."""
        fresh = self.fresh_semantics(now_s)
        cid, conf = self.evidence.update(elev, fresh, t.appearance, now_s)
        layers = {**elev.layers, **score_layers(elev, cid, conf, t, cameras_fresh=bool(fresh))}
        self.seq += 1
        return GridMap(stamp_ns=elev.stamp_ns, frame_id=elev.frame_id, resolution=elev.resolution,
                       origin=elev.origin, shape=elev.shape, robot_xy=elev.robot_xy, seq=self.seq, layers=layers)
