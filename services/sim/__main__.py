"""``python -m services.sim``: run the simulated vehicle until SIGINT/SIGTERM.

Settings come from the environment (``TTA_ROBOT``, ``TTA_ZENOH__CONNECT='["tcp/127.0.0.1:7447"]'``,
``TTA_SIM__RATE_HZ``, ``TTA_SIM__CAMERA_RATE_HZ``, ``TTA_SIM__SEED``, ``TTA_SIM__CAMERA__STEREO``,
``TTA_SIM__DROP='["lidar@20s-35s"]'``, ...); the options below override them. Faults name a stream
(``lidar``, ``odom``, ``camera_<name>``, ``stereo_<name>``) and a window of simulation time.

``tta sim dataset ...`` writes a segmentation data set instead (``tools/datasets/sim.py``).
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
from services.runtime import setup_logging
from services.sim.service import run
from services.sim.settings import SimParams, SimSettings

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


def _with_options(settings: SimSettings, args: argparse.Namespace) -> SimSettings:
    """The settings with the command-line options applied (validated again as a whole)."""
    sim = settings.sim.model_dump(exclude={"camera": {"focal_px"}})
    if args.seed is not None:
        sim["seed"] = args.seed
    sim["drop"] = [*sim["drop"], *args.drop]
    if args.stereo:
        sim["camera"]["stereo"] = True
    return settings.model_copy(update={"sim": SimParams.model_validate(sim)})


def main(argv: Sequence[str] | None = None, stop: threading.Event | None = None) -> int:
    """Run the simulator; returns the exit code (0 after a clean stop, 1 without a router, 2 on bad
    settings). ``stop`` lets an embedding process end it; signals set it too."""
    parser = argparse.ArgumentParser(prog="python -m services.sim", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    argv = list(sys.argv[1:] if argv is None else argv)
    parser.add_argument("--log-level", choices=("debug", "info", "warning", "error"),
                        help="default: TTA_LOG_LEVEL, else info")
    parser.add_argument("--seed", type=int, help="seed of the world and of all noise (TTA_SIM__SEED)")
    parser.add_argument("--drop", action="append", default=[], metavar="STREAM@T0s-T1s",
                        help="silence a stream for a window of simulation time, e.g. lidar@20s-35s (repeatable)")
    parser.add_argument("--stereo", action="store_true", help="also publish stereo pairs (TTA_SIM__CAMERA__STEREO)")
    args = parser.parse_args(argv)
    try:
        settings = _with_options(SimSettings(), args)
    except ValidationError as e:
        setup_logging(args.log_level or "info")
        log.error("invalid settings: %s", e)
        return 2
    setup_logging(args.log_level or settings.log_level)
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
