"""A minimal Foxglove WebSocket client, written from the protocol specification (foxglove/ws-protocol
``docs/spec.md``) over ``websockets`` or over :mod:`tools.ws_socket` (RFC 6455 on a plain socket): for the
bridge's tests and ``tta bench foxglove``, so the bridge is checked by code that does not share the SDK's.

What it speaks: the subprotocol handshake, ``serverInfo``, ``advertise``/``unadvertise`` (protobuf channels
whose schema is a base64 FileDescriptorSet), ``subscribe``, binary message data (opcode 0x01, uint32
subscription id, uint64 receive time [ns], payload; little-endian), ``status``, ``getParameters``,
``setParameters`` and ``parameterValues``.
"""

from __future__ import annotations

import base64
import json
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message as Proto
from websockets.sync.client import ClientConnection, connect

from tools.ws_socket import SocketWebSocket

#: Subprotocols offered: the SDK's (foxglove-sdk >= 0.x speaks the v1 protocol under this name) and the spec's.
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
OP_MESSAGE_DATA = 0x01
T = TypeVar("T")


@dataclass(frozen=True)
class MessageData:
    """One binary message-data frame: the subscription, the server's receive time [ns], the payload and
    when this client read it [s, monotonic] and [ns, wall clock]."""

    subscription_id: int
    log_time_ns: int
    payload: bytes
    t_recv: float
    t_recv_ns: int


@dataclass
class FoxgloveClient:
    """A connection to a Foxglove WebSocket server; everything received is kept, read with :meth:`wait`."""

    url: str
    timeout_s: float = 10.0
    #: ``websockets``: that library's sync client; ``socket``: :class:`tools.ws_socket.SocketWebSocket`,
    #: frames read in the caller's thread (the benchmark's, whose latency must not include the client's)
    transport: Literal["websockets", "socket"] = "websockets"
    ws: ClientConnection | SocketWebSocket = field(init=False)
    server_info: dict[str, Any] | None = field(default=None, init=False)
    channels: dict[int, dict[str, Any]] = field(default_factory=dict, init=False)
    statuses: list[dict[str, Any]] = field(default_factory=list, init=False)
    parameter_values: list[dict[str, Any]] = field(default_factory=list, init=False)
    messages: list[MessageData] = field(default_factory=list, init=False)
    subscriptions: dict[int, int] = field(default_factory=dict, init=False)
    _next_sub: int = field(default=1, init=False)

    def __post_init__(self) -> None:
        if self.transport == "socket":
            self.ws = SocketWebSocket(self.url, SUBPROTOCOLS, self.timeout_s)
        else:
            # entered at once (websockets >= 17.1 warns about a connection used outside its context manager)
            self.ws = connect(self.url, subprotocols=list(SUBPROTOCOLS), max_size=None,  # type: ignore[arg-type]
                              open_timeout=self.timeout_s).__enter__()
        self.wait(lambda: self.server_info, "serverInfo")

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- reading --------------------------------------------------------------------------------
    def poll(self, timeout_s: float) -> bool:
        """Read one frame (waiting at most ``timeout_s``); False if none came."""
        try:
            frame = self.ws.recv(timeout=timeout_s)
        except TimeoutError:
            return False
        if isinstance(frame, bytes):
            if frame[0] == OP_MESSAGE_DATA:
                sub, t = struct.unpack_from("<IQ", frame, 1)
                self.messages.append(MessageData(sub, t, frame[13:], time.monotonic(), time.time_ns()))
            return True
        m = json.loads(frame)
        op = m.get("op")
        if op == "serverInfo":
            self.server_info = m
        elif op == "advertise":
            for ch in m["channels"]:
                self.channels[int(ch["id"])] = ch
        elif op == "unadvertise":
            for i in m["channelIds"]:
                self.channels.pop(int(i), None)
        elif op == "status":
            self.statuses.append(m)
        elif op == "parameterValues":
            self.parameter_values.append(m)
        return True

    def wait(self, fn: Callable[[], T | None], what: str, timeout_s: float | None = None) -> T:
        """Read frames until ``fn()`` is truthy; AssertionError after ``timeout_s`` (default the client's)."""
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while True:
            got = fn()
            if got:
                return got
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"timed out waiting for {what} from {self.url}")
            self.poll(min(left, 0.2))

    # --- channels -------------------------------------------------------------------------------
    def channel(self, topic: str, timeout_s: float | None = None) -> dict[str, Any]:
        """The advertised channel of ``topic`` (waiting for its advertisement)."""
        def find() -> dict[str, Any] | None:
            return next((c for c in self.channels.values() if c["topic"] == topic), None)
        return self.wait(find, f"an advertisement of {topic}", timeout_s)

    def subscribe(self, topic: str, timeout_s: float | None = None) -> int:
        """Subscribe to ``topic``'s channel; returns the subscription id."""
        ch = self.channel(topic, timeout_s)
        sub = self._next_sub
        self._next_sub += 1
        self.subscriptions[sub] = int(ch["id"])
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub, "channelId": int(ch["id"])}]}))
        return sub

    def next_message(self, sub: int, after: int = 0, timeout_s: float | None = None) -> MessageData:
        """The first message of subscription ``sub`` beyond the first ``after`` received on it."""
        def find() -> MessageData | None:
            mine = [m for m in self.messages if m.subscription_id == sub]
            return mine[after] if len(mine) > after else None
        return self.wait(find, f"message {after + 1} of subscription {sub}", timeout_s)

    def count(self, sub: int) -> int:
        return sum(1 for m in self.messages if m.subscription_id == sub)

    def message_class(self, topic: str) -> type[Proto]:
        """The protobuf class of ``topic`` built from its advertised schema (a FileDescriptorSet)."""
        ch = self.channel(topic)
        if ch["encoding"] != "protobuf" or ch.get("schemaEncoding", "protobuf") != "protobuf":
            raise ValueError(f"{topic}: not a protobuf channel ({ch['encoding']}, {ch.get('schemaEncoding')})")
        fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
        pool = descriptor_pool.DescriptorPool()
        for f in fds.file:
            pool.Add(f)
        cls: type[Proto] = message_factory.GetMessageClass(pool.FindMessageTypeByName(ch["schemaName"]))
        return cls

    # --- parameters -----------------------------------------------------------------------------
    def _parameters(self, request: dict[str, Any], request_id: str) -> dict[str, Any]:
        self.ws.send(json.dumps({**request, "id": request_id}))
        return self.wait(lambda: next((p for p in self.parameter_values if p.get("id") == request_id), None),
                         f"parameterValues {request_id}")

    def get_parameters(self, names: list[str], request_id: str) -> dict[str, Any]:
        """``{name: value}`` of a getParameters request (empty names: all)."""
        r = self._parameters({"op": "getParameters", "parameterNames": names}, request_id)
        return {p["name"]: p.get("value") for p in r["parameters"]}

    def set_parameters(self, values: dict[str, Any], request_id: str) -> dict[str, Any]:
        """Send a setParameters request; ``{name: value}`` of the server's answer. Floats go with the
        ``float64`` type."""
        params = [{"name": n, "value": v, **({"type": "float64"} if isinstance(v, float) else {})}
                  for n, v in values.items()]
        r = self._parameters({"op": "setParameters", "parameters": params}, request_id)
        return {p["name"]: p.get("value") for p in r["parameters"]}
