"""The segmenter's one implementation of its step: an Image in, a SemanticImage out.

:class:`FrameSegmenter` keeps one density switch per camera: the density of a camera's last output
picks the tier (model slot) of its next frame (:mod:`.switch`). The slots were opened and checked
once (:mod:`.slots`). No I/O and no clock of its own (the caller passes the time), so the service,
``tta segment``, the accuracy harness and the benchmarks all run this same code.
"""

from __future__ import annotations

import logging
from collections import Counter

from common.classes import density
from common.errors import ConfigError
from common.messages import Image, SemanticImage
from common.settings import SegmenterTunables
from services.segmenter.settings import SegmenterParams, Tier
from services.segmenter.slots import SlotSet
from services.segmenter.switch import DensitySwitch, target_tier

log = logging.getLogger(__name__)


def tier_for(d: float, t: SegmenterTunables) -> Tier:
    """Density tier without hysteresis: ``dense`` above ``dense_above``, ``sparse`` below ``sparse_below``."""
    return target_tier(d, "moderate", t.model_copy(update={"hysteresis": 0.0}))


def load_slots(params: SegmenterParams) -> SlotSet:
    """The configured slots, loaded; a bad slots file or model never raises here (it is a problem)."""
    try:
        specs = params.resolved_slots()
    except ConfigError as e:
        return SlotSet({}, [str(e)])
    slots = SlotSet.load(specs, threads=params.threads)
    for p in slots.problems:
        log.error("segmenter degraded: %s", p)
    return slots


class FrameSegmenter:
    """Segments frames of any number of cameras, each with its own density switch."""

    def __init__(self, slots: SlotSet, tunables: SegmenterTunables | None = None) -> None:
        self.slots = slots
        self.tunables = tunables or SegmenterTunables()
        self.switches: dict[str, DensitySwitch] = {}
        self.tiers: Counter[str] = Counter()  # frames segmented per tier that ran

    def set_tunables(self, tunables: SegmenterTunables) -> None:
        """New switch thresholds, hysteresis and dwell, for every camera from its next frame on."""
        self.tunables = tunables
        for sw in self.switches.values():
            sw.tunables = tunables

    def next_tier(self, camera: str) -> Tier:
        """The tier the next frame of ``camera`` will be segmented with (``sparse`` for a new camera)."""
        sw = self.switches.get(camera)
        return "sparse" if sw is None else sw.tier

    def forget(self, camera: str) -> None:
        """Drop the switch of a camera that has gone."""
        self.switches.pop(camera, None)

    @property
    def switch_count(self) -> int:
        """Tier changes so far, all cameras together."""
        return sum(s.switches for s in self.switches.values())

    def segment(self, img: Image, now_s: float) -> SemanticImage:
        """Segment one frame with its camera's current tier, then feed its density to the switch.

        :raises InvalidInput: a bad image; :raises ModelError: no usable slot or a malformed output.
        """
        switch = self.switches.get(img.camera) or DensitySwitch(self.tunables)
        res = self.slots.predict(switch.tier, img.rgb)
        self.switches.setdefault(img.camera, switch)
        d = density(res.classes)
        switch.update(d, now_s)
        self.tiers[res.tier] += 1
        return SemanticImage(stamp_ns=img.stamp_ns, frame_id=img.frame_id, camera=img.camera,
                             classes=res.classes, confidence=res.confidence, K=img.K, dist=img.dist,
                             T_odom_camera=img.T_odom_camera, model="+".join(res.models), tier=res.tier,
                             density=d, latency_ms=res.latency_ms)
