"""Runs the system's processes as children: start in order, restart a crashed one with backoff, kill and
restart a frozen one (its ``/livez`` has not answered 200 for ``watchdog_s`` + 1 s), stop all of them
cleanly on SIGINT/SIGTERM."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field

log = logging.getLogger("tta.supervisor")

BACKOFF_MAX_S = 30.0
HEALTHY_AFTER_S = 30.0
#: A child that never answered its liveness check this long after its start is killed and restarted [s].
STARTUP_GRACE_S = 90.0
#: How often each child's liveness is asked, and how long an answer may take [s].
LIVENESS_PERIOD_S = 1.0
LIVENESS_TIMEOUT_S = 1.0


def answers_alive(url: str, timeout_s: float = LIVENESS_TIMEOUT_S) -> bool:
    """Whether ``url`` answers 200 within ``timeout_s`` (a frozen or stalled process does not)."""
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as r:
            return bool(r.status == 200)
    except (urllib.error.URLError, OSError, ValueError):
        return False


@dataclass
class Child:
    """One supervised process."""

    name: str
    argv: list[str]
    env: dict[str, str]
    proc: subprocess.Popen[bytes] | None = None
    started_at: float = 0.0
    restarts: int = 0
    restart_at: float | None = None
    exits: list[int] = field(default_factory=list)
    live_url: str | None = None
    """``http://.../livez`` of the child, or None for a child without one (the router, the simulator)."""
    last_alive: float | None = None
    checked_at: float = 0.0
    killed_unresponsive: int = 0

    def start(self) -> None:
        self.proc = subprocess.Popen(self.argv, env={**os.environ, **self.env})
        self.started_at = time.monotonic()
        self.restart_at = None
        self.last_alive = None
        log.info("started %s (pid %d)", self.name, self.proc.pid)


class Supervisor:
    """Keeps children running until :meth:`stop`."""

    def __init__(self, children: list[Child], watchdog_s: float = 5.0) -> None:
        self.children = children
        self.stopping = False
        self.watchdog_s = watchdog_s

    def start_all(self) -> None:
        for c in self.children:
            c.start()

    def poll(self) -> None:
        """Notice exits and restart with exponential backoff (reset after a healthy run)."""
        now = time.monotonic()
        for c in self.children:
            if c.proc is None or self.stopping:
                continue
            rc = c.proc.poll()
            if rc is not None and c.restart_at is None:
                if now - c.started_at > HEALTHY_AFTER_S:
                    c.restarts = 0
                delay = min(BACKOFF_MAX_S, 0.5 * 2**c.restarts)
                c.exits.append(rc)
                c.restarts += 1
                c.restart_at = now + delay
                log.error("%s exited with code %s; restarting in %.1f s", c.name, rc, delay)
            if c.restart_at is not None and now >= c.restart_at:
                c.start()
            elif rc is None and c.restart_at is None:
                self._check_liveness(c, now)

    def _check_liveness(self, c: Child, now: float) -> None:
        """Kill a child whose liveness check has failed for ``watchdog_s`` + 1 s (SIGKILL also ends a
        SIGSTOPped process); the exit is then restarted like any crash."""
        if c.live_url is None or c.proc is None or now - c.checked_at < LIVENESS_PERIOD_S:
            return
        c.checked_at = now
        if answers_alive(c.live_url):
            if c.last_alive is None:
                log.info("%s (pid %d) is alive", c.name, c.proc.pid)
            c.last_alive = time.monotonic()
            return
        since = c.last_alive if c.last_alive is not None else c.started_at
        limit = self.watchdog_s + 1.0 if c.last_alive is not None else STARTUP_GRACE_S
        if time.monotonic() - since > limit:
            log.error("%s (pid %d) has not been alive for %.1f s: killing it", c.name, c.proc.pid,
                      time.monotonic() - since)
            c.killed_unresponsive += 1
            c.proc.kill()

    def run(self, poll_s: float = 0.2) -> None:
        """Supervise until SIGINT or SIGTERM, then stop everything."""
        def on_signal(signum: int, _frame: object) -> None:
            self.stopping = True

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, on_signal)
        try:
            while not self.stopping:
                self.poll()
                time.sleep(poll_s)
        finally:
            self.stop()

    def stop(self, timeout_s: float = 5.0) -> None:
        """SIGTERM every child (last started first), then SIGKILL what is left after ``timeout_s``."""
        self.stopping = True
        live = [c for c in reversed(self.children) if c.proc is not None and c.proc.poll() is None]
        for c in live:
            assert c.proc is not None
            c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for c in live:
            assert c.proc is not None
            try:
                c.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in %.0f s; killing it", c.name, timeout_s)
                c.proc.kill()
                c.proc.wait()
        log.info("all processes stopped")
