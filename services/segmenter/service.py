"""The segmenter: camera images -> class-id images, with the scene-density tier of each frame."""

from __future__ import annotations

import logging

import zenoh

from common import keys
from common.classes import density
from common.errors import TerrainError
from common.messages import Config, Image, SemanticImage, decode, encode
from common.settings import SegmenterTunables, Tunables
from common.transport import LatestInbox, get_bytes, publisher
from services.runtime import Service, Status
from services.segmenter.model import SegmentationModel
from services.segmenter.settings import SegmenterSettings

log = logging.getLogger(__name__)


def tier_for(d: float, t: SegmenterTunables) -> str:
    """Density tier: ``dense`` above ``dense_above``, ``sparse`` below ``sparse_below``, else ``moderate``."""
    if d > t.dense_above:
        return "dense"
    if d < t.sparse_below:
        return "sparse"
    return "moderate"


class Segmenter(Service):
    """Segments the latest frame of every camera; frames it had no time for are dropped and counted."""

    name = "segmenter"

    def __init__(self, session: zenoh.Session, settings: SegmenterSettings) -> None:
        super().__init__(session, settings)
        self.model = SegmentationModel(settings.segmenter.model_path,
                                       intra_op_num_threads=settings.segmenter.threads)
        self.tunables = Tunables().segmenter
        self.tier = "sparse"
        self.pubs: dict[str, zenoh.Publisher] = {}
        self.image_in = LatestInbox(session, keys.all_camera_images(self.robot), self.wake)
        self.config_in = LatestInbox(session, keys.config(self.robot), self.wake)
        self.info.update(model=self.model.name, tier=self.tier, density=0.0, latency_ms=0.0)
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

    def step(self) -> None:
        for item in self.config_in.take():
            self._on_config(item.key, item.payload)
        for item in self.image_in.take():
            self._segment(item.key, item.payload)
        self.counters.set("dropped", self.image_in.dropped)

    def _segment(self, key: str, payload: bytes) -> None:
        self.counters.inc("received")
        try:
            img = decode(payload, Image)
            pred = self.model.predict(img.rgb)
        except TerrainError as e:
            self.reject(key, e)
            return
        self.streams.seen(f"camera/{img.camera}")
        d = density(pred.classes)
        out = SemanticImage(stamp_ns=img.stamp_ns, frame_id=img.frame_id, camera=img.camera,
                            classes=pred.classes, confidence=pred.confidence, K=img.K, dist=img.dist,
                            T_odom_camera=img.T_odom_camera, model=self.model.name, tier=self.tier,
                            density=d, latency_ms=pred.latency_ms)
        if img.camera not in self.pubs:
            self.pubs[img.camera] = publisher(self.session, keys.semantic(self.robot, img.camera))
        self.pubs[img.camera].put(encode(out))
        self.counters.inc("published")
        self.info.update(tier=self.tier, density=round(d, 4), latency_ms=round(pred.latency_ms, 2))
        self.tier = tier_for(d, self.tunables)

    def status(self) -> tuple[Status, str]:
        cams = self.streams.names("camera/")
        if cams and not any(self.streams.fresh(c) for c in cams):
            return "degraded", "all cameras stale: idle"
        if not cams:
            return "ok", "waiting for camera images"
        return "ok", ""

    def stop(self) -> None:
        super().stop()
        self.image_in.close()
        self.config_in.close()
        for p in self.pubs.values():
            p.undeclare()
