"""The segmenter: camera images -> class-id images, with the density switch choosing the model slot.

The frame step, density switch included, is :class:`.core.FrameSegmenter`; this module wires it to
Zenoh. Frames it had no time for are dropped and counted (``LatestInbox``: the latest frame per
camera wins, no queue).
"""

from __future__ import annotations

import logging
import time

import zenoh

from common import keys
from common.errors import InvalidInput
from common.messages import Config, Image, decode, encode
from common.settings import Tunables
from common.transport import LatestInbox, Received, get_bytes, publisher
from services.runtime import Service, Status, check_name, check_size
from services.segmenter.core import FrameSegmenter, load_slots
from services.segmenter.settings import TIERS, SegmenterSettings
from services.segmenter.slots import SlotSet

log = logging.getLogger(__name__)


class Segmenter(Service):
    """Segments the latest frame of every camera; frames it had no time for are dropped and counted."""

    name = "segmenter"

    def __init__(self, session: zenoh.Session, settings: SegmenterSettings, slots: SlotSet | None = None) -> None:
        super().__init__(session, settings)
        self.slots = load_slots(settings.segmenter) if slots is None else slots
        self.core = FrameSegmenter(self.slots, Tunables().segmenter)
        self.pubs: dict[str, zenoh.Publisher] = {}
        self.image_in = LatestInbox(session, keys.all_camera_images(self.robot), self.wake)
        self.config_in = LatestInbox(session, keys.config(self.robot), self.wake)
        # Health.info holds small scalars: one string per slot, "" when the tier has no model at all.
        slot_info = {f"slot_{t}": ("+".join(self.slots.names(t)) if self.slots.slots else "") for t in TIERS}
        self.info.update(tier="sparse", model="", density=0.0, latency_ms=0.0, switches=0, next_tier="sparse",
                         available=",".join(self.slots.available()), **slot_info)
        self.fetch_config()

    def fetch_config(self, timeout_s: float = 1.0) -> None:
        """Ask the fuser for the current config (at start, and again whenever the versions show a gap)."""
        key = keys.config(self.robot)
        for _, payload in get_bytes(self.session, key, timeout_s=timeout_s):
            self.handle(Received(key, payload, time.monotonic()), self._on_config, None)

    def _on_config(self, item: Received) -> None:
        """Apply a newer config. :raises DecodeError: not a Config; :raises InvalidInput: a body that
        does not validate (kind ``config``); either leaves the tunables as they were."""
        cfg = decode(item.payload, Config)
        try:
            tunables = Tunables.model_validate(cfg.body).segmenter
        except ValueError as e:
            raise InvalidInput("config body", str(e).splitlines()[0], "config") from None
        if cfg.version <= self.config_version:  # versions only grow: a replayed or late config is old news
            self.counters.inc("config_stale")
            return
        if self.config_version and cfg.version > self.config_version + 1:
            self.counters.inc("config_gap")  # changes were missed (router outage): this one is the whole tree
            log.info("config version %d -> %d: %d change(s) missed, applying the newest", self.config_version,
                     cfg.version, cfg.version - self.config_version - 1)
        self.core.set_tunables(tunables)
        self.config_version = cfg.version

    def step(self) -> None:
        for item in self.config_in.take():
            self.handle(item, self._on_config, None)
        for item in self.image_in.take():
            self.handle(item, self._segment, None)
        self.counters.set("dropped", self.image_in.dropped)

    def _segment(self, item: Received) -> None:
        self.counters.inc("received")
        if not self.slots.slots:
            self.counters.inc("unsegmented")
            return
        img = decode(item.payload, Image)
        check_size(img, self.settings.limits)
        check_name(img.camera, "camera")
        self.streams.admit(f"camera/{img.camera}")
        out = self.core.segment(img, time.monotonic())
        self.streams.seen(f"camera/{out.camera}")
        if out.camera not in self.pubs:
            self.pubs[out.camera] = publisher(self.session, keys.semantic(self.robot, out.camera))
        self.pubs[out.camera].put(encode(out))
        self.counters.inc("published")
        self.counters.inc(f"tier.{out.tier}")
        self.info.update(tier=out.tier, model=out.model, density=round(out.density, 4),
                         latency_ms=round(out.latency_ms, 2), next_tier=self.core.next_tier(out.camera),
                         switches=self.core.switch_count)

    def forget(self, stream: str) -> None:
        camera = stream.removeprefix("camera/")
        self.core.forget(camera)
        pub = self.pubs.pop(camera, None)
        if pub is not None:
            pub.undeclare()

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
