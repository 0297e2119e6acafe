"""The segmenter: camera images -> class-id images, with the density switch choosing the model slot.

Per camera, the density of the latest output picks the tier of the next frame (:mod:`.switch`); the
slots were loaded and checked at start (:mod:`.slots`). Frames it had no time for are dropped and
counted (``LatestInbox``: the latest frame per camera wins, no queue).
"""

from __future__ import annotations

import logging
import time

import zenoh

from common import keys
from common.classes import density
from common.errors import ConfigError, TerrainError
from common.messages import Config, Image, SemanticImage, decode, encode
from common.settings import SegmenterTunables, Tunables
from common.transport import LatestInbox, get_bytes, publisher
from services.runtime import Service, Status
from services.segmenter.settings import TIERS, SegmenterSettings, Tier
from services.segmenter.slots import SlotSet
from services.segmenter.switch import DensitySwitch, target_tier

log = logging.getLogger(__name__)


def tier_for(d: float, t: SegmenterTunables) -> Tier:
    """Density tier without hysteresis: ``dense`` above ``dense_above``, ``sparse`` below ``sparse_below``."""
    return target_tier(d, "moderate", t.model_copy(update={"hysteresis": 0.0}))


def load_slots(settings: SegmenterSettings) -> SlotSet:
    """The configured slots, loaded; a bad slots file or model never raises here (it is a problem)."""
    params = settings.segmenter
    try:
        specs = params.resolved_slots()
    except ConfigError as e:
        return SlotSet({}, [str(e)])
    slots = SlotSet.load(specs, threads=params.threads)
    for p in slots.problems:
        log.error("segmenter degraded: %s", p)
    return slots


class Segmenter(Service):
    """Segments the latest frame of every camera; frames it had no time for are dropped and counted."""

    name = "segmenter"

    def __init__(self, session: zenoh.Session, settings: SegmenterSettings, slots: SlotSet | None = None) -> None:
        super().__init__(session, settings)
        self.slots = load_slots(settings) if slots is None else slots
        self.tunables = Tunables().segmenter
        self.switches: dict[str, DensitySwitch] = {}
        self.pubs: dict[str, zenoh.Publisher] = {}
        self.image_in = LatestInbox(session, keys.all_camera_images(self.robot), self.wake)
        self.config_in = LatestInbox(session, keys.config(self.robot), self.wake)
        # Health.info holds small scalars: one string per slot, "" when the tier has no model at all.
        slot_info = {f"slot_{t}": ("+".join(self.slots.names(t)) if self.slots.slots else "") for t in TIERS}
        self.info.update(tier="sparse", model="", density=0.0, latency_ms=0.0, switches=0, next_tier="sparse",
                         available=",".join(self.slots.available()), **slot_info)
        for _, payload in get_bytes(session, keys.config(self.robot), timeout_s=1.0):
            self._on_config(keys.config(self.robot), payload)

    def _on_config(self, key: str, payload: bytes) -> None:
        try:
            cfg = decode(payload, Config)
            tunables = Tunables.model_validate(cfg.body).segmenter
        except (TerrainError, ValueError) as e:
            self.counters.inc("config_rejected")
            log.warning("ignoring config on %s: %s", key, e)
            return
        self.tunables, self.config_version = tunables, cfg.version
        for sw in self.switches.values():
            sw.tunables = tunables

    def step(self) -> None:
        for item in self.config_in.take():
            self._on_config(item.key, item.payload)
        for item in self.image_in.take():
            self._segment(item.key, item.payload)
        self.counters.set("dropped", self.image_in.dropped)

    def _segment(self, key: str, payload: bytes) -> None:
        self.counters.inc("received")
        if not self.slots.slots:
            self.counters.inc("unsegmented")
            return
        try:
            img = decode(payload, Image)
            switch = self.switches.setdefault(img.camera, DensitySwitch(self.tunables))
            res = self.slots.predict(switch.tier, img.rgb)
        except TerrainError as e:
            self.reject(key, e)
            return
        self.streams.seen(f"camera/{img.camera}")
        d = density(res.classes)
        model = "+".join(res.models)
        out = SemanticImage(stamp_ns=img.stamp_ns, frame_id=img.frame_id, camera=img.camera,
                            classes=res.classes, confidence=res.confidence, K=img.K, dist=img.dist,
                            T_odom_camera=img.T_odom_camera, model=model, tier=res.tier,
                            density=d, latency_ms=res.latency_ms)
        if img.camera not in self.pubs:
            self.pubs[img.camera] = publisher(self.session, keys.semantic(self.robot, img.camera))
        self.pubs[img.camera].put(encode(out))
        self.counters.inc("published")
        self.counters.inc(f"tier.{res.tier}")
        switch.update(d, time.monotonic())
        self.info.update(tier=res.tier, model=model, density=round(d, 4), latency_ms=round(res.latency_ms, 2),
                         next_tier=switch.tier, switches=sum(s.switches for s in self.switches.values()))

    def status(self) -> tuple[Status, str]:
        if not self.slots.slots:
            return "down", "no usable segmentation model: " + "; ".join(self.slots.problems)
        problems = "; ".join(self.slots.problems)
        cams = self.streams.names("camera/")
        if cams and not any(self.streams.fresh(c) for c in cams):
            return "degraded", "; ".join(x for x in ("all cameras stale: idle", problems) if x)
        if problems:
            return "degraded", problems
        if not cams:
            return "ok", "waiting for camera images"
        return "ok", ""

    def stop(self) -> None:
        super().stop()
        self.image_in.close()
        self.config_in.close()
        for p in self.pubs.values():
            p.undeclare()
