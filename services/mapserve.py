"""Serving the latest GridMap: the Zenoh queryable and the REST endpoint share this one object."""

from __future__ import annotations

import threading

import zenoh

from common import layers as L
from common.gridmap import MapQuery, parse_query, render_png, select
from common.messages import GridMap, encode
from common.transport import MSGPACK, PNG


class LatestMap:
    """The latest map of one name, with its full msgpack encoding cached (most gets want it all)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._map: GridMap | None = None
        self._payload: bytes | None = None

    def set(self, m: GridMap, payload: bytes | None = None) -> bytes:
        """Store a new map; returns its full encoding."""
        payload = encode(m) if payload is None else payload
        with self._lock:
            self._map, self._payload = m, payload
        return payload

    def get(self) -> GridMap | None:
        with self._lock:
            return self._map

    def render(self, q: MapQuery) -> tuple[bytes, str] | None:
        """(payload, media type) for a parsed query, None when no map exists yet; ValueError on bad query."""
        with self._lock:
            m, payload = self._map, self._payload
        if m is None or payload is None:
            return None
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
