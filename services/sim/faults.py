"""Faults on demand: windows of simulation time during which one stream is not published.

A fault is written ``STREAM@T0s-T1s`` (the ``s`` is optional): ``lidar@20s-35s``, ``camera_front@5-9``.
Streams: ``lidar``, ``odom``, ``camera_<name>`` (that camera's image), ``stereo_<name>`` (its stereo
pair). A window is half-open, ``T0 <= t < T1``, in seconds since the simulator started.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass

from common.errors import ConfigError
from common.keys import CHUNK_CHARS

_SPEC = re.compile(rf"^(?P<stream>{CHUNK_CHARS})@(?P<t0>\d+(?:\.\d*)?)s?-(?P<t1>\d+(?:\.\d*)?)s?$")


@dataclass(frozen=True)
class Fault:
    """Stream ``stream`` is silent for ``t0_s <= t < t1_s`` [s of simulation time]."""

    stream: str
    t0_s: float
    t1_s: float

    def covers(self, stream: str, t_s: float) -> bool:
        return stream == self.stream and self.t0_s <= t_s < self.t1_s


def parse_fault(spec: str) -> Fault:
    """``"lidar@20s-35s"`` -> Fault("lidar", 20, 35); raises ConfigError on anything else."""
    m = _SPEC.match(spec.strip())
    if m is None:
        raise ConfigError(f"fault {spec!r}: expected STREAM@T0s-T1s, e.g. lidar@20s-35s")
    fault = Fault(m["stream"], float(m["t0"]), float(m["t1"]))
    if not fault.t0_s < fault.t1_s:
        raise ConfigError(f"fault {spec!r}: the window must end after it starts")
    return fault


def stream_names(cameras: Iterable[str]) -> tuple[str, ...]:
    """Every stream a fault can name for a simulator with these cameras."""
    cams = tuple(cameras)
    return ("lidar", "odom", *(f"camera_{c}" for c in cams), *(f"stereo_{c}" for c in cams))


class Faults:
    """The configured windows; ``active(stream, t)`` tells whether a stream is silenced at ``t``."""

    def __init__(self, specs: Iterable[str], streams: Iterable[str]) -> None:
        self.faults = tuple(parse_fault(s) for s in specs)
        known = set(streams)
        unknown = sorted({f.stream for f in self.faults} - known)
        if unknown:
            raise ConfigError(f"fault on unknown stream(s) {unknown}; streams are {sorted(known)}")

    def active(self, stream: str, t_s: float) -> bool:
        return any(f.covers(stream, t_s) for f in self.faults)
