"""Subscriptions to ROS 2 topics over Zenoh that keep what rmw_zenoh puts beside the payload (the
attachment), either the latest sample per key (sensor streams: a slow worker never builds a queue) or
every sample in order (TF and odometry: each one is a transform the tree needs)."""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass

import zenoh
import zenoh.ext as zx

from common.transport import Received

#: Samples an in-order inbox holds at most; older ones are dropped (and counted) beyond it.
MAX_QUEUE = 4096


@dataclass(frozen=True)
class RosSample(Received):
    """One received sample: key, CDR payload, arrival time [s, monotonic] and the attachment bytes (None
    when the sample had none)."""

    attachment: bytes | None = None


class RosInbox:
    """The samples of one key expression since the last :meth:`take`.

    :param keep_all: keep every sample in arrival order (up to :data:`MAX_QUEUE`), else only the latest
        per concrete key.
    :param history: an advanced subscriber that also fetches what TRANSIENT_LOCAL publishers already
        published (their cache; rmw_zenoh and zenoh-bridge-ros2dds keep one for latched topics such as
        ``/tf_static``), and publishers that appear later.
    """

    def __init__(self, session: zenoh.Session, keyexpr: str, wake: threading.Event, *, keep_all: bool = False,
                 history: bool = False) -> None:
        self.keyexpr = keyexpr
        self.keep_all = keep_all
        self.received = 0
        self.dropped = 0
        self._wake = wake
        self._lock = threading.Lock()
        self._queue: deque[RosSample] = deque()
        self._latest: dict[str, RosSample] = {}
        self._sub: zenoh.Subscriber[None] | zx.AdvancedSubscriber[None]
        if history:
            self._sub = zx.declare_advanced_subscriber(
                session, keyexpr, self._on_sample, history=zx.HistoryConfig(detect_late_publishers=True))
        else:
            self._sub = session.declare_subscriber(keyexpr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        att = sample.attachment
        item = RosSample(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic(),
                         att.to_bytes() if att is not None else None)
        with self._lock:
            self.received += 1
            if self.keep_all:
                if len(self._queue) >= MAX_QUEUE:
                    self._queue.popleft()
                    self.dropped += 1
                self._queue.append(item)
            else:
                if item.key in self._latest:
                    self.dropped += 1
                self._latest[item.key] = item
        self._wake.set()

    def fetch(self, session: zenoh.Session, timeout_s: float = 2.0) -> None:
        """Ask the queryables on the key expression for what they hold (without waiting): the replies
        arrive like samples (the fuser's latest map when the bridge starts after it)."""

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                self._on_sample(reply.ok)

        session.get(self.keyexpr, on_reply, timeout=timeout_s)

    def take(self) -> list[RosSample]:
        """Everything since the last take: in arrival order, or the latest per key."""
        with self._lock:
            if self.keep_all:
                items = list(self._queue)
                self._queue.clear()
            else:
                items = list(self._latest.values())
                self._latest.clear()
        return items

    def close(self) -> None:
        self._sub.undeclare()  # type: ignore[no-untyped-call]  # the union hides the zenoh exclusion
