"""``tta bench links``: what each key costs a link, with the whole system (``tta up``, simulator at its
nominal rates) running, and what the bounded remote streams cost next to their targets.

A Zenoh client subscribed to ``tta/robot/**`` counts the bytes of every sample per key; figures are the
median over whole seconds (20; ``--quick`` 4) in MB/s (10^6 bytes). Keys are grouped by kind: a
stream of several sensors or services (cameras, semantic images, health) is their sum. Next to them:

- ``remote_preview_mb_s``: ``map/fused/preview`` at its defaults (2 Hz, ``t_fused``, ``elevation``,
  ``class_id``: common/preview.py), target < 1 MB/s; ``full_fused_mb_s`` is the map it stands for;
- ``dashboard_mb_s``: what the built-in dashboard's page pulls over HTTP while open (its poll: the
  ``t_fused`` PNG, the map's meta and the fleet health every second, the config every 2 s), measured
  by making the same requests once a second;
- ``preview_error_t_fused`` and ``preview_error_elevation_m``: the largest difference between a preview
  and the fused map it was made from (quantisation, not a speed), so the saving is seen with its price.
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from collections.abc import Callable

import httpx
import numpy as np
import zenoh

from common import keys
from common import layers as L
from common.messages import GridMap, MapPreview, decode
from common.preview import expand
from common.settings import ZenohSettings
from common.timing import median
from common.transport import open_session
from tools.bench.base import Benchmark
from tools.bench.fuser import wait_for_fused
from tools.launch import start_system

ROBOT = "robot"
#: figure -> predicate on the key's part after ``tta/<robot>/``.
KINDS: dict[str, Callable[[str], bool]] = {
    "lidar_mb_s": lambda rest: rest.startswith("sensor/lidar/"),
    "camera_images_mb_s": lambda rest: rest.startswith("sensor/camera/") and rest.endswith("/image"),
    "stereo_pairs_mb_s": lambda rest: rest.startswith("sensor/camera/") and rest.endswith("/stereo"),
    "odom_mb_s": lambda rest: rest == "odom",
    "semantic_mb_s": lambda rest: rest.startswith("semantic/"),
    "map_elevation_mb_s": lambda rest: rest == "map/elevation",
    "full_fused_mb_s": lambda rest: rest == "map/fused",
    "remote_preview_mb_s": lambda rest: rest == "map/fused/preview",
    "health_mb_s": lambda rest: rest.startswith("health/"),
    "config_mb_s": lambda rest: rest == "config",
}
FIGURES = {
    **{k: f"{k.removesuffix('_mb_s').replace('_', ' ')} on the bus [MB/s], median over whole seconds"
       for k in KINDS},
    "total_mb_s": "every key together [MB/s]",
    "full_fused_hz": "map/fused messages per second",
    "remote_preview_hz": "map/fused/preview messages per second",
    "dashboard_mb_s": "the built-in dashboard's HTTP poll while open [MB/s]",
    "preview_error_t_fused": "largest |preview - fused| of t_fused, against the fused map it was made from",
    "preview_error_elevation_m": "largest |preview - fused| of elevation, against the fused map it was made from [m]",
    "preview_pairs": "previews compared with the fused map they were made from",
}
TARGETS = {"remote_preview_mb_s": 1.0}


class Meter:
    """Bytes and messages per key per whole second since ``t0``, and the maps for the error figures."""

    def __init__(self, t0: float) -> None:
        self.t0 = t0
        self.lock = threading.Lock()
        self.bytes: dict[str, dict[int, int]] = defaultdict(lambda: defaultdict(int))
        self.count: dict[str, dict[int, int]] = defaultdict(lambda: defaultdict(int))
        self._last_fused: bytes | None = None
        #: (preview, the fused map published just before it): the fuser publishes both from one step, in
        #: that order; several fused maps may share a stamp (re-fused on each class image), so the pair is
        #: taken by arrival and checked by stamp and seq.
        self.pairs: list[tuple[bytes, bytes]] = []

    def on_sample(self, sample: zenoh.Sample) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        sec = int(time.monotonic() - self.t0)
        rest = key.split("/", 2)[2] if key.count("/") >= 2 else key
        with self.lock:
            self.bytes[rest][sec] += len(payload)
            self.count[rest][sec] += 1
            if rest == "map/fused":
                self._last_fused = payload
            elif rest == "map/fused/preview" and self._last_fused is not None and len(self.pairs) < 100:
                self.pairs.append((payload, self._last_fused))

    def per_second(self, match: Callable[[str], bool], seconds: range, counts: bool = False) -> float:
        src = self.count if counts else self.bytes
        with self.lock:
            totals = [sum(v.get(s, 0) for k, v in src.items() if match(k)) for s in seconds]
        return median([float(t) for t in totals])


def dashboard_poll(api: str) -> int:
    """Bytes of one second of the dashboard's poll (dashboard.js: map PNG, meta, health each second; the
    config every two seconds, so half of it)."""
    got = 0
    with httpx.Client(base_url=api, timeout=10.0) as c:
        for path in ("/maps/fused?format=png&layers=t_fused", "/maps/fused/meta", "/health"):
            got += len(c.get(path).content)
        got += len(c.get("/config").content) // 2
    return got


def run(quick: bool) -> dict[str, float]:
    seconds = 4 if quick else 20
    system = start_system()
    try:
        wait_for_fused(system.api, 120.0)
        session = open_session(ZenohSettings(mode="client", connect=[system.router]))
        meter = Meter(time.monotonic())
        sub = session.declare_subscriber(f"{keys.root(ROBOT)}/**", meter.on_sample)
        try:
            time.sleep(1.5)  # the first whole second starts after the subscription is in place
            first = int(time.monotonic() - meter.t0) + 1
            dash: list[float] = []
            while int(time.monotonic() - meter.t0) < first + seconds:
                t = time.monotonic()
                dash.append(float(dashboard_poll(system.api)))
                time.sleep(max(0.0, 1.0 - (time.monotonic() - t)))
        finally:
            sub.undeclare()
            session.close()
    finally:
        system.stop()
    window = range(first, first + seconds)
    out = {k: meter.per_second(match, window) / 1e6 for k, match in KINDS.items()}
    out["total_mb_s"] = meter.per_second(lambda k: True, window) / 1e6
    out["full_fused_hz"] = meter.per_second(KINDS["full_fused_mb_s"], window, counts=True)
    out["remote_preview_hz"] = meter.per_second(KINDS["remote_preview_mb_s"], window, counts=True)
    out["dashboard_mb_s"] = median(dash) / 1e6
    errs_t, errs_e = [], []
    for raw, raw_fused in meter.pairs:
        p, m = decode(raw, MapPreview), decode(raw_fused, GridMap)
        if (p.stamp_ns, p.seq) != (m.stamp_ns, m.seq):
            continue
        back = expand(p)
        ok_t, ok_e = np.isfinite(m.layers[L.T_FUSED]), np.isfinite(m.layers[L.ELEVATION])
        errs_t.append(float(np.abs(back.layers[L.T_FUSED][ok_t] - m.layers[L.T_FUSED][ok_t]).max(initial=0.0)))
        errs_e.append(float(np.abs(back.layers[L.ELEVATION][ok_e] - m.layers[L.ELEVATION][ok_e]).max(initial=0.0)))
    out["preview_error_t_fused"] = max(errs_t, default=float("nan"))
    out["preview_error_elevation_m"] = max(errs_e, default=float("nan"))
    out["preview_pairs"] = float(len(errs_t))
    return out


BENCHMARK = Benchmark("links", "bytes per second of every key with the system running, and of the bounded "
                      "remote streams (map/fused/preview, the dashboard) next to their targets", FIGURES, TARGETS, run)
