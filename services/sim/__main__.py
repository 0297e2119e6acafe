"""``python -m services.sim``: run the synthetic data source until SIGINT/SIGTERM.

Settings come from the environment (``TTA_ROBOT``, ``TTA_ZENOH__CONNECT='["tcp/127.0.0.1:7447"]'``,
``TTA_SIM__RATE_HZ``, ``TTA_SIM__CAMERA_RATE_HZ``, ``TTA_SIM__SEED``, ...).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from types import FrameType

import zenoh
from pydantic import ValidationError

from common.transport import open_session
from services.sim.service import SimSettings, run

log = logging.getLogger("services.sim")


@contextmanager
def _stop_on_signals(stop: threading.Event) -> Iterator[None]:
    """Set ``stop`` on SIGINT/SIGTERM while inside; restores the previous handlers on exit."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        log.info("signal %s: stopping", signal.Signals(signum).name)
        stop.set()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def main(argv: Sequence[str] | None = None, stop: threading.Event | None = None) -> int:
    """Run the simulator; returns the exit code (0 after a clean stop, 1 without a router, 2 on bad
    settings). ``stop`` lets an embedding process end it; signals set it too."""
    parser = argparse.ArgumentParser(prog="python -m services.sim", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--log-level", default="info", choices=("debug", "info", "warning", "error"))
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        settings = SimSettings()
    except ValidationError as e:
        log.error("invalid settings: %s", e)
        return 2
    stop = stop if stop is not None else threading.Event()
    with _stop_on_signals(stop):
        try:
            session = open_session(settings.zenoh)
        except zenoh.ZError as e:
            log.error("cannot join Zenoh (%s %s): %s", settings.zenoh.mode, settings.zenoh.connect, e)
            return 1
        with session:
            run(session, settings, stop)
    return 0


if __name__ == "__main__":
    sys.exit(main())
