"""The fuser: elevation map + semantic images -> T_g, T_a, T_f on ``map/fused``; owns the tunables."""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from common import keys
from common import layers as L
from common.classes import N_CLASSES, UNKNOWN
from common.errors import TerrainError
from common.geometry import GridGeometry, check_rigid, shifted
from common.gridmap import geometry_of
from common.kernels import evidence
from common.kernels.semantic import block_top, blocks_of, hits, surface, to_cells
from common.kernels.traversability import appearance_score, fuse, geometric_score
from common.messages import Config, GridMap, Health, SemanticImage, decode, encode
from common.settings import AppearanceSettings, Tunables
from common.transport import MSGPACK, LatestInbox, publisher, queryable
from services.fuser.config_store import ConfigStore
from services.fuser.settings import FuserSettings
from services.mapserve import LatestMap
from services.runtime import Service, Status

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Seen:
    """A message with its arrival time [s, monotonic]."""

    msg: Any
    t_recv: float


#: class_id layer value per uint8 class id: the id itself, NaN for UNKNOWN (255) and other non-classes.
_ID_LAYER = np.full(256, np.nan, np.float32)
_ID_LAYER[:N_CLASSES] = np.arange(N_CLASSES)


def score_layers(elev: GridMap, class_id: np.ndarray, class_conf: np.ndarray, t: Tunables,
                 cameras_fresh: bool) -> dict[str, np.ndarray]:
    """T_g from the features, T_a from the classes, T_f by the fusion mode (geometry alone without cameras).

    ``class_id`` is uint8 per cell (``UNKNOWN`` = 255 where no class is known), ``class_conf`` float32.
    """
    ly = elev.layers
    g = geometric_score(ly[L.SLOPE_DEG], ly[L.STEP_M], ly[L.ROUGHNESS_M], t.traversability)
    if cameras_fresh:
        t_a = appearance_score(class_id, t.class_score_table())
    else:
        t_a = np.full(elev.shape, np.nan, np.float32)
    f = t.fusion
    t_f = fuse(g.t_geometric, t_a, f.mode, f.w_geometric, f.w_appearance)
    return {L.T_SLOPE: g.t_slope, L.T_STEP: g.t_step, L.T_ROUGHNESS: g.t_roughness,
            L.T_GEOMETRIC: g.t_geometric, L.CLASS_ID: _ID_LAYER.take(class_id), L.CLASS_CONFIDENCE: class_conf,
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
        self._leaders: tuple[np.ndarray, np.ndarray] | None = None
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
        summary = evidence.mask_weak(*self._leaders, self._total, a.min_evidence)
        cid = to_cells(summary.class_id, b, elev.shape, UNKNOWN)
        conf = to_cells(summary.confidence, b, elev.shape)
        unknown = np.isnan(elev.layers[L.ELEVATION])
        cid[unknown] = UNKNOWN
        conf[unknown] = np.nan
        return cid, conf


class Fuser(Service):
    """Fuses on every new elevation map or semantic image; serves maps, config and fleet health."""

    name = "fuser"

    def __init__(self, session: zenoh.Session, settings: FuserSettings) -> None:
        super().__init__(session, settings)
        self.fs = settings
        self.store = ConfigStore(settings.fuser.state_path, settings.fuser.initial_config)
        self.config_version = self.store.current()[1]
        r = self.robot
        self.elevation = LatestMap()
        self.fused = LatestMap()
        self.semantics: dict[str, Seen] = {}
        self.peers: dict[str, Seen] = {}
        self._dirty = threading.Event()
        self.elev_in = LatestInbox(session, keys.map_key(r, "elevation"), self.wake)
        self.sem_in = LatestInbox(session, keys.all_semantic(r), self.wake)
        self.health_in = LatestInbox(session, keys.all_health(r), None)
        self.fused_pub = publisher(session, keys.map_key(r, "fused"))
        self.config_pub = publisher(session, keys.config(r), drop=False)
        self.fused_q = queryable(session, keys.map_key(r, "fused"), self.fused.reply)
        self.config_q = queryable(session, keys.config(r), lambda p: (self.config_payload(), MSGPACK))
        self.seq = 0
        self.evidence = Evidence()
        self.publish_config()

    # --- config ---------------------------------------------------------------------------------
    def config_payload(self) -> bytes:
        t, v = self.store.current()
        return encode(Config(stamp_ns=time.time_ns(), frame_id="", version=v, body=t.model_dump()))

    def publish_config(self) -> None:
        self.config_pub.put(self.config_payload())

    def patch_config(self, update: dict[str, Any]) -> tuple[Tunables, int]:
        """Validate and apply a partial update, publish it, and re-fuse at the next pass."""
        t, v = self.store.patch(update)
        self.config_version = v
        self.publish_config()
        self._dirty.set()
        self.wake.set()
        return t, v

    # --- processing -----------------------------------------------------------------------------
    def step(self) -> None:
        now = time.monotonic()
        for item in self.health_in.take():
            try:
                h = decode(item.payload, Health)
            except TerrainError as e:
                self.reject(item.key, e)
                continue
            self.peers[h.service] = Seen(h, item.t_recv)
        changed = self._dirty.is_set()
        self._dirty.clear()
        for item in self.sem_in.take():
            self.counters.inc("received")
            try:
                s = decode(item.payload, SemanticImage)
                check_rigid(s.T_odom_camera, "T_odom_camera")
            except TerrainError as e:
                self.reject(item.key, e)
                continue
            self.semantics[s.camera] = Seen(s, item.t_recv)
            self.streams.seen(f"camera/{s.camera}", item.t_recv)
            changed = True
        for item in self.elev_in.take():
            self.counters.inc("received")
            try:
                m = decode(item.payload, GridMap)
                missing = [n for n in (L.ELEVATION, L.SLOPE_DEG, L.STEP_M, L.ROUGHNESS_M) if n not in m.layers]
                if missing:
                    raise TerrainError(f"elevation map lacks layers {missing}")
            except TerrainError as e:
                self.reject(item.key, e)
                continue
            self.elevation.set(m, item.payload)
            self.streams.seen("map/elevation", item.t_recv)
            changed = True
        if changed and self.elevation.get() is not None:
            self.publish_fused(now)

    def fresh_semantics(self, now: float) -> list[SemanticImage]:
        limit = self.settings.stale_after_s
        live = [s for s in self.semantics.values() if now - s.t_recv <= limit]
        return [s.msg for s in sorted(live, key=lambda s: s.msg.stamp_ns)]

    def publish_fused(self, now: float) -> None:
        elev = self.elevation.get()
        assert elev is not None
        t, v = self.store.current()
        fresh = self.fresh_semantics(now)
        cid, conf = self.evidence.update(elev, fresh, t.appearance, now)
        layers = {**elev.layers, **score_layers(elev, cid, conf, t, cameras_fresh=bool(fresh))}
        self.seq += 1
        m = GridMap(stamp_ns=elev.stamp_ns, frame_id=elev.frame_id, resolution=elev.resolution,
                    origin=elev.origin, shape=elev.shape, robot_xy=elev.robot_xy, seq=self.seq, layers=layers)
        self.fused_pub.put(self.fused.set(m))
        self.counters.inc("published")
        self.info["fused_config_version"] = v

    # --- health ---------------------------------------------------------------------------------
    def status(self) -> tuple[Status, str]:
        if not self.streams.fresh("map/elevation"):
            return "degraded", "no fresh elevation map"
        if not self.streams.any_fresh("camera/"):
            return "degraded", "all cameras stale: t_fused = t_geometric"
        return "ok", ""

    def fleet(self) -> dict[str, dict[str, Any]]:
        """Latest health of every service (this one computed now); silent services are ``down``."""
        now = time.monotonic()
        out: dict[str, dict[str, Any]] = {}
        for name in keys.SERVICES:
            if name == self.name:
                h, age = self.health(), 0.0
            elif name in self.peers:
                h, age = self.peers[name].msg, now - self.peers[name].t_recv
            else:
                out[name] = {"service": name, "status": "down", "detail": "never heard from"}
                continue
            d = {k: getattr(h, k) for k in ("service", "status", "sensors", "counters", "config_version",
                                             "detail", "info")}
            d["age_s"] = round(age, 3)
            if age > self.fs.fuser.service_timeout_s:
                d["status"], d["detail"] = "down", f"silent for {age:.1f} s"
            out[name] = d
        return out

    def stop(self) -> None:
        super().stop()
        for inbox in (self.elev_in, self.sem_in, self.health_in):
            inbox.close()
        for q in (self.fused_q, self.config_q):
            q.undeclare()
        self.fused_pub.undeclare()
        self.config_pub.undeclare()
