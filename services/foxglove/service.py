"""The Foxglove bridge: our keys for one robot in, Foxglove WebSocket channels out (protobuf schemas from
``common.foxglove``), the fuser's tunables as parameters (docs/foxglove.md).

Every message is decoded and checked (a bad one is rejected, counted by kind, and changes nothing); only
what some client subscribes to is converted. Maps and images are rate-limited per topic: one arriving
before its slot waits for it, a newer one replacing it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass
from functools import partial

import foxglove
import numpy as np
import zenoh
from foxglove import Channel, Context, Parameter, Schema, StatusLevel
from foxglove.websocket import Capability, ChannelView, Client, ServerListener, WebSocketServer

from common import keys
from common.errors import InvalidInput
from common.foxglove.convert import schema
from common.foxglove.view import HEALTH_TOPIC, TF_TOPIC, View, main_topic, schema_class, topic_of
from common.messages import (
    Config,
    GridMap,
    Health,
    Image,
    MapPreview,
    Message,
    Odometry,
    PointCloud,
    SemanticImage,
    decode,
    decode_any,
)
from common.preview import expand
from common.transport import LatestInbox, Received
from services.foxglove.params import STATUS_ID, TunableParameters
from services.foxglove.settings import FoxgloveSettings
from services.runtime import Service, Status, check_name, check_size

log = logging.getLogger(__name__)
FUSED_STREAM = "map/fused"


@dataclass
class Bucket:
    """A token bucket: on average at most ``rate_hz`` messages per second, at most ``burst`` at once (so a
    stream at the rate itself, with jitter, is never held back)."""

    rate_hz: float
    burst: float = 2.0
    tokens: float = 2.0
    t: float | None = None

    def _refill(self, now: float) -> None:
        if self.t is not None:
            self.tokens = min(self.burst, self.tokens + max(0.0, now - self.t) * self.rate_hz)
        self.t = now if self.t is None else max(self.t, now)

    def ready(self, now: float) -> bool:
        self._refill(now)
        return self.tokens >= 1.0

    def take(self, now: float) -> None:
        self._refill(now)
        self.tokens -= 1.0

    def wait_s(self, now: float) -> float:
        """How long until :meth:`ready` [s]."""
        self._refill(now)
        return max(0.0, (1.0 - self.tokens) / self.rate_hz)


@dataclass
class Pending:
    """The latest message of a rate-limited topic that arrived before its slot."""

    key: str
    msg: Message


class Listener(ServerListener):
    """The SDK's callbacks (on its threads): subscriptions counted, parameters served from the tunables."""

    def __init__(self, bridge: FoxgloveBridge) -> None:
        self.bridge = bridge
        self._lock = threading.Lock()
        self.subscriptions: dict[str, int] = {}

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            self.subscriptions[channel.topic] = self.subscriptions.get(channel.topic, 0) + 1
        self.bridge.counters.inc("subscribe")

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            n = self.subscriptions.get(channel.topic, 0) - 1
            if n > 0:
                self.subscriptions[channel.topic] = n
            else:
                self.subscriptions.pop(channel.topic, None)

    def count(self) -> int:
        """Subscriptions of all clients to all channels."""
        with self._lock:
            return sum(self.subscriptions.values())

    def on_get_parameters(self, client: Client, param_names: list[str], request_id: str | None = None
                          ) -> list[Parameter]:
        return self.bridge.params.get(param_names)

    def on_set_parameters(self, client: Client, parameters: list[Parameter], request_id: str | None = None
                          ) -> list[Parameter]:
        try:
            return self.bridge.params.set(parameters)
        except Exception as e:  # the boundary: a client's request must not reach the SDK as an exception
            self.bridge.reject.internal("(set parameters)", e)
            return self.bridge.params.get([p.name for p in parameters])

    def on_parameters_subscribe(self, param_names: list[str]) -> None:
        return None

    def on_parameters_unsubscribe(self, param_names: list[str]) -> None:
        return None


class FoxgloveBridge(Service):
    """One subscription per stream kind, one Foxglove channel per topic (created when its first message
    arrives, so that a client can subscribe before anything is converted for it)."""

    name = "foxglove"

    def __init__(self, session: zenoh.Session, settings: FoxgloveSettings) -> None:
        super().__init__(session, settings)
        self.p = p = settings.foxglove
        r = self.robot
        self.view = View(max_points=p.max_points, jpeg_quality=p.jpeg_quality, layers=p.layers,
                         resend_s=p.tf_resend_s)
        if p.link == "remote":  # nothing that would pull full-size streams over the link
            self.inputs: list[tuple[LatestInbox, type[Message]]] = [
                (LatestInbox(session, keys.map_preview(r, "fused"), self.wake), MapPreview),
                (LatestInbox(session, keys.odom(r), self.wake), Odometry),
                (LatestInbox(session, keys.all_health(r), self.wake), Health),
            ]
        else:
            self.inputs = [
                (LatestInbox(session, keys.map_key(r, "fused"), self.wake), GridMap),  # first: the latency that counts
                (LatestInbox(session, keys.odom(r), self.wake), Odometry),
                (LatestInbox(session, keys.map_key(r, "elevation"), self.wake), GridMap),
                (LatestInbox(session, keys.all_lidars(r), self.wake), PointCloud),
                (LatestInbox(session, keys.all_camera_images(r), self.wake), Image),
                (LatestInbox(session, keys.all_semantic(r), self.wake), SemanticImage),
                (LatestInbox(session, keys.all_health(r), self.wake), Health),
            ]
        self.config_in = LatestInbox(session, keys.config(r), self.wake)
        self._config_replies: list[Received] = []
        self._replies_lock = threading.Lock()
        token = p.rest_token.get_secret_value() if p.writable() and p.rest_token is not None else None
        self.params = TunableParameters(self.counters, p.fuser_url, token, p.rest_timeout_s, self._status)
        self.context = Context()
        self.channels: dict[str, Channel] = {}
        self._channels_lock = threading.Lock()
        self.buckets: dict[str, Bucket] = {}
        self.pending: dict[str, Pending] = {}
        self._map_ms: deque[float] = deque(maxlen=200)  # Zenoh arrival (or slot) -> handed to the server [ms]
        self.listener = Listener(self)
        self.server: WebSocketServer | None = None
        self.port = 0  # the WebSocket server's, once started
        for topic in (topic_of(keys.map_key(r, "fused")), topic_of(keys.map_key(r, "elevation")), TF_TOPIC,
                      HEALTH_TOPIC):
            self.channel(topic)
        self.info.update({"writable": self.params.writable, "max_points": p.max_points})

    # --- the server -----------------------------------------------------------------------------
    def start(self) -> None:
        self.server = foxglove.start_server(name=self.p.name, host=self.p.host, port=self.p.port,
                                            capabilities=[Capability.Parameters], server_listener=self.listener,
                                            context=self.context, message_backlog_size=self.p.message_backlog)
        self.port = self.server.port
        self.info["port"] = self.port
        log.info("foxglove bridge on ws://%s:%d (parameters %s)", self.p.host, self.port,
                 "writable" if self.params.writable else "read-only")
        self.session.get(keys.config(self.robot), self._on_config_reply, timeout=2.0)
        super().start()

    def _on_config_reply(self, reply: zenoh.Reply) -> None:
        if reply.ok is not None:
            with self._replies_lock:
                self._config_replies.append(Received(str(reply.ok.key_expr), reply.ok.payload.to_bytes(),
                                                     time.monotonic()))
            self.wake.set()

    def _status(self, message: str, error: bool) -> None:
        if self.server is not None:
            self.server.publish_status(message, StatusLevel.Error if error else StatusLevel.Info, STATUS_ID)

    def channel(self, topic: str) -> Channel:
        with self._channels_lock:
            ch = self.channels.get(topic)
            if ch is None:
                name, data = schema(schema_class(topic))
                ch = self.channels[topic] = Channel(topic, schema=Schema(name=name, encoding="protobuf", data=data),
                                                    message_encoding="protobuf", context=self.context)
            return ch

    def wanted(self, topic: str) -> bool:
        """Whether a client subscribes to ``topic`` (the SDK's own view of its sinks)."""
        with self._channels_lock:
            ch = self.channels.get(topic)
        return ch is not None and ch.has_sinks()

    # --- the loop -------------------------------------------------------------------------------
    def step(self) -> None:
        with self._replies_lock:
            replies, self._config_replies = self._config_replies, []
        for item in [*replies, *self.config_in.take()]:
            self.handle(item, self._on_config, None)
        for inbox, cls in self.inputs:
            for item in inbox.take():
                self.handle(item, partial(self._on_message, cls), None)
        now = time.monotonic()
        wait_s = type(self).idle_wait_s
        for topic, pend in list(self.pending.items()):
            if self._slot_open(topic, pend.msg, now):
                del self.pending[topic]
                self.handle(Received(pend.key, b"", now), partial(self._send_pending, pend, now), None)
            else:  # wake up when its slot opens, not at the next idle turn
                wait_s = min(wait_s, max(0.001, self.buckets[topic].wait_s(now)))
        self.idle_wait_s = wait_s
        self.counters.set("dropped", sum(i.dropped for i, _ in self.inputs))
        self.info["subscriptions"] = self.listener.count()

    def _on_config(self, item: Received) -> None:
        c = decode(item.payload, Config)
        changed = self.params.update(c.version, c.body)
        self.config_version = self.params.version
        if changed and self.server is not None:
            self.server.publish_parameter_values(changed)

    def _on_message(self, cls: type[Message], item: Received) -> None:
        self.counters.inc("received")
        msg = decode_any(item.payload)
        if not isinstance(msg, cls):
            raise InvalidInput(item.key, f"a {cls.__name__} is expected here, got a {type(msg).__name__}", "schema")
        check_size(msg, self.settings.limits)
        key = item.key
        if isinstance(msg, MapPreview):  # the remote link's fused map: shown as the map it stands for
            key = keys.map_key(self.robot, msg.map)
            msg = expand(msg)
            item = Received(key, item.payload, item.t_recv)
        topic = main_topic(key, msg)
        if topic is None:
            return
        if isinstance(msg, PointCloud | Image | SemanticImage):
            check_name(keys.last_chunk(item.key, 2 if isinstance(msg, Image) else 1), "sensor")
        stream = topic.removeprefix("/tta/")
        if not isinstance(msg, Odometry | Health):
            self.streams.admit(stream)
            self.streams.seen(stream, item.t_recv)
        self.channel(topic)  # advertised from the first message on, converted once someone subscribes
        if not self._slot_open(topic, msg, item.t_recv):
            if topic in self.pending:
                self.counters.inc("superseded")
            self.pending[topic] = Pending(item.key, msg)
            return
        self.pending.pop(topic, None)
        self._send(item.key, msg, item.t_recv)

    def _send_pending(self, pend: Pending, now: float, _: Received) -> None:
        self._send(pend.key, pend.msg, now)

    def _rate_hz(self, msg: Message) -> float | None:
        """The rate limit of a topic of this kind [Hz] (None: not rate-limited)."""
        if isinstance(msg, GridMap):
            return self.p.map_hz
        if isinstance(msg, Image | SemanticImage):
            return self.p.camera_hz
        return None

    def _slot_open(self, topic: str, msg: Message, now: float) -> bool:
        bucket = self.buckets.get(topic)
        return bucket is None or bucket.ready(now)

    def _send(self, key: str, msg: Message, now: float) -> None:
        topic = main_topic(key, msg)
        pairs = self.view.add(key, msg, wanted=self.wanted)
        hz = self._rate_hz(msg)
        if topic is not None and hz is not None and any(t == topic for t, _ in pairs):
            self.buckets.setdefault(topic, Bucket(hz)).take(now)
        for t, proto in pairs:
            self.channel(t).log(proto.SerializeToString(), log_time=msg.stamp_ns)
            self.counters.inc("published")
            self.counters.inc(f"published.{topic_kind(t)}")
        if isinstance(msg, GridMap) and pairs:
            self._map_ms.append((time.monotonic() - now) * 1e3)
            self.info["map_in_bridge_p50_ms"] = round(float(np.median(self._map_ms)), 3)

    def forget(self, stream: str) -> None:
        self.pending.pop("/tta/" + stream, None)

    # --- health ---------------------------------------------------------------------------------
    def status(self) -> tuple[Status, str]:
        if self.server is None:
            return "down", "WebSocket server not started"
        if not self.streams.fresh(FUSED_STREAM):
            return "degraded", "no fresh fused map"
        return "ok", ""

    def stop(self) -> None:
        super().stop()
        if self.server is not None:
            self.server.stop()
        for inbox, _ in self.inputs:
            inbox.close()
        self.config_in.close()


def topic_kind(topic: str) -> str:
    """``map``, ``lidar``, ``camera``, ``semantic``, ``health`` or ``tf``: what the counters name a topic by."""
    parts = topic.strip("/").split("/")
    if parts[0] != keys.PREFIX or len(parts) < 2:
        return parts[0]
    return parts[2] if parts[1] == "sensor" and len(parts) > 2 else parts[1]
