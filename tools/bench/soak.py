"""``tta bench soak --minutes N``: the whole system (``tta up`` with the simulator at its nominal rates) for N
minutes, and per minute: end-to-end latency (cloud published -> first fused map stamped with it) p50 and
p99, CPU share and resident memory of every process, and the frames the services dropped.

Its last output line is one JSON object: ``latency_p50_ms`` and ``latency_p99_ms`` (lists, one value per
minute), ``rss_mb`` and ``cpu_share`` (objects: process name -> list, one value per minute), ``dropped``
(object: service -> list), ``samples`` (per minute) and the trend figures: the last minute of each series
against the second (``*_last_vs_second``, a ratio; the first minute includes start-up and is left out; null with fewer
than three minutes). The JSON is strict: a minute without a latency sample has null.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import msgpack
import zenoh

from common import keys
from common.messages import GridMap, decode
from common.settings import ZenohSettings
from common.timing import percentile
from common.transport import open_session
from tools.bench.fuser import wait_for_fused
from tools.bench.sim import cpu_ticks
from tools.launch import System, start_system

SERVICES = ("fuser", "mapper", "segmenter", "sim", "router")


@dataclass
class Process:
    """One process of the running system, read from /proc."""

    name: str
    pid: int
    ticks: int = 0
    t: float = 0.0


def _children(parent: int) -> dict[str, int]:
    """Name (the module a child runs: fuser, mapper, ...; ``router`` for ``tta.cli router``) -> pid."""
    out: dict[str, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmd = (stat.parent / "cmdline").read_bytes().split(b"\0")
        except (OSError, IndexError):
            continue
        if int(fields[1]) != parent or len(cmd) < 3:
            continue
        module = cmd[2].decode()
        name = "router" if module == "tta.cli" else module.rsplit(".", 1)[-1]
        out[name] = int(stat.parent.name)
    return out


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


@dataclass
class Latency:
    """Cloud arrival times by stamp, and the latencies of the fused maps that carried them."""

    clouds: dict[int, float] = field(default_factory=dict)
    lat_ms: list[float] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_cloud(self, sample: zenoh.Sample) -> None:
        t = time.perf_counter()
        stamp = int(msgpack.unpackb(sample.payload.to_bytes(), raw=False)["stamp_ns"])
        with self.lock:
            self.clouds[stamp] = t
            if len(self.clouds) > 1000:  # a cloud never fused does not stay forever
                self.clouds.pop(next(iter(self.clouds)))

    def on_fused(self, sample: zenoh.Sample) -> None:
        t = time.perf_counter()
        m = decode(sample.payload.to_bytes(), GridMap)
        with self.lock:
            t_cloud = self.clouds.pop(m.stamp_ns, None)
            if t_cloud is not None:
                self.lat_ms.append((t - t_cloud) * 1e3)

    def take(self) -> list[float]:
        with self.lock:
            out, self.lat_ms = self.lat_ms, []
        return out


def _dropped(api: str) -> dict[str, int]:
    try:
        body = httpx.get(api + "/health", timeout=5.0).json()
    except (httpx.HTTPError, ValueError):
        return {}
    return {name: int(s.get("counters", {}).get("dropped", 0)) for name, s in body.get("services", {}).items()}


def soak(minutes: int, minute_s: float = 60.0, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the system ``minutes`` windows of ``minute_s`` seconds; the per-window series."""
    system: System = start_system()
    series: dict[str, Any] = {"latency_p50_ms": [], "latency_p99_ms": [], "samples": [],
                              "rss_mb": {}, "cpu_share": {}, "dropped": {}}
    try:
        wait_for_fused(system.api, timeout_s=120.0)
        procs = {n: Process(n, pid) for n, pid in _children(system.proc.pid).items()}
        clk = os.sysconf("SC_CLK_TCK")
        lat = Latency()
        with open_session(ZenohSettings(mode="client", connect=[system.router])) as s:
            subs = [s.declare_subscriber(keys.all_lidars("robot"), lat.on_cloud),
                    s.declare_subscriber(keys.map_key("robot", "fused"), lat.on_fused)]
            for p in procs.values():
                p.ticks, p.t = cpu_ticks(p.pid), time.monotonic()
            dropped0 = _dropped(system.api)
            for k in range(minutes):
                time.sleep(minute_s)  # a measurement window, not a synchronisation
                window = lat.take()
                series["latency_p50_ms"].append(round(percentile(window, 50), 2) if window else None)
                series["latency_p99_ms"].append(round(percentile(window, 99), 2) if window else None)
                series["samples"].append(len(window))
                for p in procs.values():
                    ticks, t = cpu_ticks(p.pid), time.monotonic()
                    series["cpu_share"].setdefault(p.name, []).append(round((ticks - p.ticks) / clk / (t - p.t), 3))
                    series["rss_mb"].setdefault(p.name, []).append(round(_rss_mb(p.pid), 1))
                    p.ticks, p.t = ticks, t
                dropped = _dropped(system.api)
                for name, n in dropped.items():
                    series["dropped"].setdefault(name, []).append(n - dropped0.get(name, 0))
                dropped0 = dropped
                if progress is not None:
                    progress(f"minute {k + 1}/{minutes}: p50 {series['latency_p50_ms'][-1]} ms, "
                             f"p99 {series['latency_p99_ms'][-1]} ms, {len(window)} samples")
            for sub in subs:
                sub.undeclare()
    finally:
        system.stop()
    return series | trends(series)


def trends(series: dict[str, Any]) -> dict[str, float | None]:
    """The last minute of each series against the second (null with fewer than three minutes)."""
    out: dict[str, float | None] = {}

    def ratio(xs: list[float | None]) -> float | None:
        if len(xs) < 3 or not xs[1] or xs[-1] is None or xs[1] is None:
            return None
        return round(xs[-1] / xs[1], 3)

    out["latency_p99_last_vs_second"] = ratio(series["latency_p99_ms"])
    for name, xs in series["rss_mb"].items():
        out[f"rss_{name}_last_vs_second"] = ratio(xs)
    return out
