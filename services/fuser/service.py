"""The fuser: elevation map + semantic images -> T_g, T_a, T_f on ``map/fused``; owns the tunables."""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

import zenoh
from pydantic import ValidationError

from common import keys
from common.errors import InvalidInput
from common.gridmap import MapQuery, parse_query, select
from common.messages import Config, GridMap, Health, SemanticImage, decode, encode
from common.preview import make_preview
from common.settings import Tunables
from common.transport import MSGPACK, LatestInbox, Received, publisher, queryable
from services.fuser.config_store import ConfigStore
from services.fuser.fusion import Fusion, check_elevation
from services.fuser.schemas import ServiceHealth
from services.fuser.settings import FuserSettings
from services.mapserve import LatestMap
from services.runtime import Service, Status, check_name, check_size

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Peer:
    """Another service's latest health, with its arrival time [s, monotonic]."""

    health: Health
    t_recv: float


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
        self.peers: dict[str, Peer] = {}
        self._dirty = threading.Event()
        self.elev_in = LatestInbox(session, keys.map_key(r, "elevation"), self.wake)
        self.sem_in = LatestInbox(session, keys.all_semantic(r), self.wake)
        self.health_in = LatestInbox(session, keys.all_health(r), self.wake)
        self.fused_pub = publisher(session, keys.map_key(r, "fused"))
        self.config_pub = publisher(session, keys.config(r), drop=False)
        self.fused_q = queryable(session, keys.map_key(r, "fused"), self.fused.reply)
        self.preview_pub = publisher(session, keys.map_preview(r, "fused"))
        self.preview_q = queryable(session, keys.map_preview(r, "fused"), self.preview_reply)
        self._preview_s = -float("inf")
        self.config_q = queryable(session, keys.config(r), lambda p: (self.config_payload(), MSGPACK))
        self.fusion = Fusion(settings.stale_after_s)
        self._config_lock = threading.Lock()
        self._config_published_s = 0.0
        self.publish_config()

    # --- config ---------------------------------------------------------------------------------
    def config_payload(self) -> bytes:
        t, v = self.store.current()
        return encode(Config(stamp_ns=time.time_ns(), frame_id="", version=v, body=t.model_dump()))

    def publish_config(self) -> None:
        """Publish the current config; serialised, so the last one out is the newest version."""
        with self._config_lock:
            self.config_pub.put(self.config_payload())
            self._config_published_s = time.monotonic()

    def patch_config(self, update: dict[str, Any]) -> tuple[Tunables, int]:
        """Validate a partial update, persist it, apply and publish it, and re-fuse at the next pass.

        Raises:
            pydantic.ValidationError: the merged tree does not validate; nothing changes or is published.
            StateWriteError: the state file could not be written; nothing changes or is published.
        """
        t, v = self.store.patch(update)
        self.config_version = v
        self.publish_config()
        self._dirty.set()
        self.wake.set()
        return t, v

    # --- processing -----------------------------------------------------------------------------
    def step(self) -> None:
        now = time.monotonic()
        if now - self._config_published_s > self.fs.fuser.config_republish_s:
            self.publish_config()  # again now and then: a subscriber that missed a change (router outage) catches up
        for item in self.health_in.take():
            self.handle(item, self._on_health, None)
        changed = self._dirty.is_set()
        self._dirty.clear()
        for item in self.sem_in.take():
            changed |= self.handle(item, self._on_semantic, False)
        for item in self.elev_in.take():
            changed |= self.handle(item, self._on_elevation, False)
        if changed and self.elevation.get() is not None:
            self.publish_fused(now)

    def _on_health(self, item: Received) -> None:
        """A peer's health, kept only when it names a known service and came on that service's key."""
        h = decode(item.payload, Health)
        known = h.service in keys.SERVICES or h.service in keys.OPTIONAL_SERVICES
        if not known or item.key != keys.health(self.robot, h.service):
            raise InvalidInput(item.key, f"health of {h.service!r} on another service's key", "spoofed")
        if h.service != self.name:
            self.peers[h.service] = Peer(h, item.t_recv)

    def _on_semantic(self, item: Received) -> bool:
        self.counters.inc("received")
        s = decode(item.payload, SemanticImage)
        check_size(s, self.settings.limits)
        check_name(s.camera, "camera")
        self.streams.admit(f"camera/{s.camera}")
        self.fusion.add_semantic(s, item.t_recv)
        self.streams.seen(f"camera/{s.camera}", item.t_recv)
        return True

    def _on_elevation(self, item: Received) -> bool:
        self.counters.inc("received")
        m = decode(item.payload, GridMap)
        check_size(m, self.settings.limits)
        check_elevation(m)
        self.elevation.set(m, item.payload)
        self.streams.seen("map/elevation", item.t_recv)
        return True

    def forget(self, stream: str) -> None:
        if stream.startswith("camera/"):
            self.fusion.forget(stream.removeprefix("camera/"))

    def publish_fused(self, now: float) -> None:
        elev = self.elevation.get()
        assert elev is not None
        t, v = self.store.current()
        fused = self.fusion.fuse(elev, t, now)
        self.fused_pub.put(self.fused.set(fused))
        self.counters.inc("published")
        self.info["fused_config_version"] = v
        rate = self.fs.fuser.preview_rate_hz
        if rate > 0 and now - self._preview_s >= 1.0 / rate:
            self._preview_s = now
            self.preview_pub.put(encode(make_preview(fused, "fused", self.fs.fuser.preview_layers)))
            self.counters.inc("published.preview")

    def preview_reply(self, params: dict[str, str]) -> tuple[bytes, zenoh.Encoding] | None:
        """The latest fused map as a MapPreview: the published layers, or ``layers=a,b``; ``bbox=`` crops.

        :raises ValueError: a bad selector, or ``format`` other than msgpack (the queryable's error reply).
        """
        q = parse_query(params)
        if q.format != "msgpack":
            raise ValueError("a preview is msgpack only")
        now = self.fused.current()
        if now is None:
            return None
        m = select(now[0], MapQuery(q.layers or tuple(self.fs.fuser.preview_layers), q.bbox))
        return encode(make_preview(m, "fused", None)), MSGPACK

    # --- health ---------------------------------------------------------------------------------
    def status(self) -> tuple[Status, str]:
        """Degraded while the tunables were recovered from a bad state file (until the next PATCH), without a
        fresh elevation map, or with every camera stale; the detail names each problem."""
        problems = [self.store.recovered] if self.store.recovered else []
        if not self.streams.fresh("map/elevation"):
            problems.append("no fresh elevation map")
        elif not self.streams.any_fresh("camera/"):
            problems.append("all cameras stale: t_fused = t_geometric")
        return ("degraded", "; ".join(problems)) if problems else ("ok", "")

    def fleet(self) -> dict[str, ServiceHealth]:
        """Latest health of every service (this one computed now) and of each optional service heard from;
        silent services are ``down``, and so are those whose health does not fit the REST schema (sensors,
        info), with a detail that says so."""
        now = time.monotonic()
        out: dict[str, ServiceHealth] = {}
        for name in (*keys.SERVICES, *(n for n in keys.OPTIONAL_SERVICES if n in self.peers)):
            if name == self.name:
                h, age = self.health(), 0.0
            elif name in self.peers:
                h, age = self.peers[name].health, now - self.peers[name].t_recv
            else:
                out[name] = ServiceHealth(service=name, status="down", detail="never heard from")
                continue
            try:
                entry = ServiceHealth(service=h.service, status=h.status, sensors=h.sensors, counters=h.counters,
                                      config_version=h.config_version, detail=h.detail, info=h.info,
                                      age_s=round(age, 3))
            except ValidationError as e:
                errors = e.errors(include_url=False, include_input=False)
                where = ".".join(str(p) for p in errors[0]["loc"])
                more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
                log.debug("health of %s does not validate: %s", name, e)
                entry = ServiceHealth(service=name, status="down", age_s=round(age, 3),
                                      detail=f"health is invalid: {where}: {errors[0]['msg']}{more}")
            if age > self.fs.fuser.service_timeout_s:
                entry = entry.model_copy(update={"status": "down", "detail": f"silent for {age:.1f} s"})
            out[name] = entry
        return out

    def stop(self) -> None:
        super().stop()
        for inbox in (self.elev_in, self.sem_in, self.health_in):
            inbox.close()
        for q in (self.fused_q, self.config_q, self.preview_q):
            q.undeclare()
        self.fused_pub.undeclare()
        self.preview_pub.undeclare()
        self.config_pub.undeclare()
