"""Serving the latest GridMap: the Zenoh queryable and the REST endpoint share this one object."""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable

import numpy as np
import zenoh

from common import layers as L
from common.gridmap import MapQuery, parse_query, render_png, select
from common.messages import GridMap, encode
from common.transport import MSGPACK, PNG

#: A served map is re-aged in steps of this much [s]: a map replaced at the sensors' rates is never
#: re-encoded, a stale one once a step, however many clients ask.
REAGE_AFTER_S = 1.0


class LatestMap:
    """The latest map of one name, with its full msgpack encoding cached (most gets want it all).

    A map that is not replaced keeps ageing: served :data:`REAGE_AFTER_S` or more after it was stored,
    its ``age_s`` layer is advanced by the time since, in whole steps, each step encoded once (DESIGN.md
    section 6: the last map, with its age, while the sensors are stale).
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._lock = threading.Lock()
        self._clock = clock
        self._map: GridMap | None = None
        self._payload: bytes | None = None
        self._stored_s = 0.0
        self._aged: tuple[float, GridMap, bytes] | None = None  # (step it was aged to [s], map, encoding)

    def set(self, m: GridMap, payload: bytes | None = None) -> bytes:
        """Store a new map; returns its full encoding."""
        payload = encode(m) if payload is None else payload
        with self._lock:
            self._map, self._payload, self._stored_s, self._aged = m, payload, self._clock(), None
        return payload

    def get(self) -> GridMap | None:
        """The map as stored (its ``age_s`` as of then)."""
        with self._lock:
            return self._map

    def current(self) -> tuple[GridMap, bytes] | None:
        """The map and its full encoding as they should be served now (re-aged when it has grown old)."""
        with self._lock:
            m, payload, stored, cached = self._map, self._payload, self._stored_s, self._aged
        if m is None or payload is None:
            return None
        step = (self._clock() - stored) // REAGE_AFTER_S * REAGE_AFTER_S
        if step <= 0 or L.AGE_S not in m.layers:
            return m, payload
        if cached is not None and cached[0] == step:
            return cached[1], cached[2]
        layers = {**m.layers, L.AGE_S: (m.layers[L.AGE_S] + np.float32(step)).astype(np.float32)}
        aged = dataclasses.replace(m, layers=layers)
        out = (step, aged, encode(aged))
        with self._lock:
            if self._map is m:  # not replaced meanwhile
                self._aged = out
        return out[1], out[2]

    def render(self, q: MapQuery) -> tuple[bytes, str] | None:
        """(payload, media type) for a parsed query, None when no map exists yet; ValueError on bad query."""
        now = self.current()
        if now is None:
            return None
        m, payload = now
        if q.format == "png":
            name = q.layers[0] if q.layers else (L.T_FUSED if L.T_FUSED in m.layers else L.ELEVATION)
            sub = select(m, MapQuery((name,), q.bbox))
            return render_png(sub.layers[name], name), "image/png"
        if q.layers is None and q.bbox is None:
            return payload, "application/msgpack"
        return encode(select(m, q)), "application/msgpack"

    def reply(self, params: dict[str, str]) -> tuple[bytes, zenoh.Encoding] | None:
        """Zenoh queryable handler (see common.transport.queryable)."""
        out = self.render(parse_query(params))
        if out is None:
            return None
        return out[0], (PNG if out[1] == "image/png" else MSGPACK)
