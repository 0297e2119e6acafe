"""Shared fixtures: loopback Zenoh (router in-process, multicast off), free ports, polling."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

import pytest
import zenoh

from common.settings import ZenohSettings
from common.transport import open_session
from tools.launch import free_port

REPO = Path(__file__).resolve().parents[1]
T = TypeVar("T")


def wait_for(fn: Callable[[], T], timeout_s: float = 10.0, interval_s: float = 0.05, what: str = "condition") -> T:
    """Poll ``fn`` until it returns something truthy; fail the test after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    last: T | None = None
    while time.monotonic() < deadline:
        last = fn()
        if last:
            return last
        time.sleep(interval_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what} (last value {last!r})")


@pytest.fixture
def router_endpoint() -> Iterator[str]:
    """An in-process Zenoh router on a free loopback port."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(ZenohSettings(mode="router", listen=[endpoint], connect=[]))
    try:
        yield endpoint
    finally:
        router.close()


@pytest.fixture
def client(router_endpoint: str) -> Callable[[], zenoh.Session]:
    """Factory of client sessions connected to the test router; all closed at teardown."""
    sessions: list[zenoh.Session] = []

    def make() -> zenoh.Session:
        s = open_session(ZenohSettings(mode="client", connect=[router_endpoint]))
        sessions.append(s)
        return s

    yield make  # type: ignore[misc]
    for s in sessions:
        s.close()


def zenoh_settings(endpoint: str) -> ZenohSettings:
    return ZenohSettings(mode="client", connect=[endpoint])
