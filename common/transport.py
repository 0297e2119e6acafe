"""The one module that talks to Zenoh: sessions from settings, publishers, latest-wins inboxes,
queryables and liveliness tokens.

Services receive an open session; they never build Zenoh configuration themselves.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from common.settings import TLS_SCHEMES, ZenohSettings

log = logging.getLogger(__name__)

MSGPACK = zenoh.Encoding("application/msgpack")
PNG = zenoh.Encoding.IMAGE_PNG


def zenoh_config(s: ZenohSettings) -> zenoh.Config:
    """Build a zenoh.Config: explicit endpoints, multicast scouting only when asked for, and the TLS and
    user/password keys that are set (none by default)."""
    conf: dict[str, Any] = {
        "mode": s.mode,
        "connect": {"endpoints": list(s.connect)},
        "listen": {"endpoints": list(s.listen)},
        "scouting": {"multicast": {"enabled": s.multicast_scouting}, "gossip": {"enabled": s.gossip}},
        "transport": {"link": {"tx": {"lease": s.lease_ms}}},
    }
    if s.mode == "client":
        conf["connect"]["timeout_ms"] = s.connect_timeout_ms
    elif s.mode == "peer":
        conf["connect"]["timeout_ms"] = -1
        conf["connect"]["exit_on_failure"] = False
        if not s.listen:
            conf["listen"]["endpoints"] = ["tcp/127.0.0.1:0"]
    tls = _tls_section(s)
    if tls:
        conf["transport"]["link"]["tls"] = tls
        if not any(e.startswith(TLS_SCHEMES) for e in [*s.connect, *conf["listen"]["endpoints"]]):
            # Not refused in the settings: `tta up` sets the endpoints of its children, not its own.
            log.warning("TLS settings are set but no endpoint uses tls/: this session is not encrypted")
    usrpwd = _usrpwd_section(s)
    if usrpwd:
        conf["transport"]["auth"] = {"usrpwd": usrpwd}
    return zenoh.Config.from_json5(json.dumps(conf))


def _tls_section(s: ZenohSettings) -> dict[str, Any]:
    """``transport.link.tls`` keys for the TLS settings that are set."""
    files = {
        "root_ca_certificate": s.tls_root_ca,
        "listen_certificate": s.tls_listen_certificate,
        "listen_private_key": s.tls_listen_private_key,
        "connect_certificate": s.tls_connect_certificate,
        "connect_private_key": s.tls_connect_private_key,
    }
    out: dict[str, Any] = {k: str(v) for k, v in files.items() if v is not None}
    if s.tls_mtls:
        out["enable_mtls"] = True
    return out


def _usrpwd_section(s: ZenohSettings) -> dict[str, str]:
    """``transport.auth.usrpwd`` keys: own credentials when connecting, the users file when listening."""
    out: dict[str, str] = {}
    password = s.usrpwd_password()
    if s.user is not None and password is not None:
        out["user"] = s.user
        out["password"] = password
    if s.users_file is not None:
        out["dictionary_file"] = str(s.users_file)
    return out


def open_session(s: ZenohSettings) -> zenoh.Session:
    """Open a session; a client waits up to ``connect_timeout_ms`` for its router, then raises ZError."""
    return zenoh.open(zenoh_config(s))


def publisher(session: zenoh.Session, key: str, *, drop: bool = True, express: bool = False) -> zenoh.Publisher:
    """Declare a msgpack publisher; ``drop`` = latest-wins streams (sensors, maps) drop under congestion."""
    cc = zenoh.CongestionControl.DROP if drop else zenoh.CongestionControl.BLOCK
    return session.declare_publisher(key, encoding=MSGPACK, congestion_control=cc, express=express)


def token(session: zenoh.Session, key: str) -> zenoh.LivelinessToken:
    """Declare a liveliness token that disappears with the session."""
    return session.liveliness().declare_token(key)


@dataclass(frozen=True)
class Received:
    """One sample taken from an inbox: its concrete key, payload bytes and arrival time [s, monotonic]."""

    key: str
    payload: bytes
    t_recv: float


class LatestInbox:
    """Latest-sample-wins mailbox per concrete key under one subscription.

    The Zenoh callback only stores bytes, so a slow consumer never builds a queue: a sample that is
    replaced before it was taken counts as dropped. ``wake`` (shared by several inboxes) is set on
    every arrival, so one worker can wait for any of its streams.
    """

    def __init__(self, session: zenoh.Session, keyexpr: str, wake: threading.Event | None = None) -> None:
        self.keyexpr = keyexpr
        self._cond = threading.Condition()
        self._wake = wake
        self._latest: dict[str, Received] = {}
        self.dropped = 0
        self.received = 0
        self._sub = session.declare_subscriber(keyexpr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        item = Received(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic())
        with self._cond:
            self.received += 1
            if item.key in self._latest:
                self.dropped += 1
            self._latest[item.key] = item
            self._cond.notify_all()
        if self._wake is not None:
            self._wake.set()

    def take(self) -> list[Received]:
        """Everything that arrived since the last take (one per key), without waiting."""
        with self._cond:
            items = list(self._latest.values())
            self._latest.clear()
        return items

    def wait(self, timeout_s: float) -> list[Received]:
        """Block until something arrives or ``timeout_s`` passes, then take."""
        with self._cond:
            if not self._latest:
                self._cond.wait(timeout_s)
        return self.take()

    def close(self) -> None:
        self._sub.undeclare()


Replier = Callable[[dict[str, str]], tuple[bytes, zenoh.Encoding] | None]


def queryable(session: zenoh.Session, key: str, reply: Replier) -> zenoh.Queryable[None]:
    """Answer gets on ``key``: ``reply(parameters)`` returns (payload, encoding), or None for no data.

    A ValueError from ``reply`` becomes an error reply with its message (a bad selector).
    """

    def on_query(query: zenoh.Query) -> None:
        with query:
            params = {str(k): str(v) for k, v in query.parameters}  # type: ignore[attr-defined]
            try:
                out = reply(params)
            except ValueError as e:
                query.reply_err(str(e).encode())
                return
            if out is not None:
                query.reply(key, out[0], encoding=out[1])

    return session.declare_queryable(key, on_query, complete=True)


def get_bytes(session: zenoh.Session, selector: str, timeout_s: float = 2.0) -> list[tuple[str, bytes]]:
    """All ok replies to a get, as (key, payload)."""
    out = []
    for r in session.get(selector, timeout=timeout_s):
        if r.ok is not None:
            out.append((str(r.ok.key_expr), r.ok.payload.to_bytes()))
    return out


def alive_keys(session: zenoh.Session, keyexpr: str, timeout_s: float = 1.0) -> list[str]:
    """Keys of the liveliness tokens currently matching ``keyexpr``."""
    return [str(r.ok.key_expr) for r in session.liveliness().get(keyexpr, timeout=timeout_s) if r.ok is not None]
