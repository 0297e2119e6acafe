"""A Zenoh router in one process (the Python binding in router mode), for machines without zenohd."""

from __future__ import annotations

import logging
import signal
import threading

from common.settings import ZenohSettings
from common.transport import open_session

log = logging.getLogger(__name__)


def run_router(listen: str, stop: threading.Event) -> None:
    """Route on ``listen`` (multicast scouting off) until ``stop`` is set."""
    session = open_session(ZenohSettings(mode="router", listen=[listen], connect=[]))
    log.info("zenoh router listening on %s", listen)
    try:
        stop.wait()
    finally:
        session.close()


def main(listen: str) -> None:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    run_router(listen, stop)
