"""``python -m tools.bench.sim``: how fast the simulator renders, and its CPU share at nominal rates.

``--frames N`` times N LiDAR scans and N camera frames (with depth) from poses spread over the lap and
prints the median and 90th percentile of the wall time and the median CPU time [ms]. ``--cpu-seconds S``
starts an in-process Zenoh router on a free loopback port and ``python -m services.sim`` as a child with
the default settings, lets it warm up, then reads the child's CPU time from ``/proc/<pid>/stat`` over S
seconds and counts what arrived: the CPU share is of one core (1.0 = one core busy).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import zenoh

from common import keys
from common.messages import encode
from common.settings import ZenohSettings
from common.timing import median, percentile, timed_each
from common.transport import open_session
from services.sim.lidar import lidar_scan
from services.sim.rig import Capture, Rig
from services.sim.settings import SimParams
from tools.bench.base import Benchmark
from tools.launch import free_port


def _stats(fn: Callable[[int], object], n: int) -> tuple[float, float, float]:
    """Median and 90th percentile of the wall time, and median of this thread's CPU time [ms]."""
    wall, cpu = timed_each(fn, n)
    return median(wall), percentile(wall, 90), median(cpu)


def timings(n: int) -> dict[str, tuple[float, float, float]]:
    """(median, p90, median CPU) [ms] of a scan, a camera frame, and the messages built and encoded from
    them; the CPU time excludes waiting for a core when other processes compete for it."""
    rig = Rig(SimParams())
    ts = np.linspace(0.0, rig.vehicle.lap.length_m / rig.vehicle.speed_mps, n, endpoint=False)

    def scan(i: int) -> object:
        rig.scene.set_time(float(ts[i]))
        return lidar_scan(rig.scene, rig.true_base(float(ts[i])) @ rig.T_base_lidar, rig.lidar,
                          np.random.default_rng(i))

    def capture(i: int) -> Capture:
        return Capture(float(ts[i]), int(ts[i] * 1e9))

    return {
        "lidar_scan": _stats(scan, n),
        "camera_frame": _stats(lambda i: rig.frame("front", capture(i)), n),
        "cloud_message_encoded": _stats(lambda i: encode(rig.cloud(capture(i))), n),
        "image_message_encoded": _stats(lambda i: encode(rig.image("front", capture(i))), n),
        "stereo_pair_encoded": _stats(lambda i: encode(rig.stereo("front", capture(i))), n),
    }


def cpu_ticks(pid: int) -> int:
    """CPU time (user + system) of process ``pid`` so far [clock ticks], from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])  # utime + stime [clock ticks]


def cpu_share(seconds: float, warmup_s: float = 3.0) -> dict[str, object]:
    """Run ``python -m services.sim`` against a loopback router; its CPU share and message rates."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    counts: Counter[str] = Counter()
    lock = threading.Lock()

    def count(sample: zenoh.Sample) -> None:
        with lock:
            counts[str(sample.key_expr)] += 1

    env = {**os.environ, "TTA_ZENOH__CONNECT": json.dumps([endpoint])}
    with (open_session(ZenohSettings(mode="router", listen=[endpoint], connect=[])),
          open_session(ZenohSettings(mode="client", connect=[endpoint])) as listener):
        sub = listener.declare_subscriber(f"{keys.root('robot')}/**", count)
        proc = subprocess.Popen([sys.executable, "-m", "services.sim", "--log-level", "warning"], env=env)
        try:
            time.sleep(warmup_s)  # a fixed wait: this measures a steady state, it synchronises nothing
            with lock:
                counts.clear()
            c0, t0 = cpu_ticks(proc.pid), time.monotonic()
            time.sleep(seconds)
            c1, t1 = cpu_ticks(proc.pid), time.monotonic()
            with lock:
                rates = {k: round(v / (t1 - t0), 2) for k, v in sorted(counts.items())}
        finally:
            proc.terminate()
            proc.wait(timeout=10)
            sub.undeclare()
    share = (c1 - c0) / os.sysconf("SC_CLK_TCK") / (t1 - t0)
    return {"cpu_share_of_one_core": round(share, 3), "seconds": round(t1 - t0, 2), "rates_hz": rates}


STAGES = ("lidar_scan", "camera_frame", "cloud_message_encoded", "image_message_encoded", "stereo_pair_encoded")
FIGURES = {
    **{f"{k}_{stat}_ms": f"{k.replace('_', ' ')}: {what} [ms]" for k in STAGES
       for stat, what in (("median", "wall median"), ("p90", "wall p90"), ("cpu", "CPU median"))},
    "cpu_share_of_one_core": "python -m services.sim at nominal rates: CPU share of one core",
    "lidar_rate_hz": "clouds published per second at nominal rates",
    "odom_rate_hz": "odometry messages per second",
    "camera_image_rate_hz": "camera images per second, all cameras",
}


def run(quick: bool = False) -> dict[str, float]:
    fig: dict[str, float] = {}
    for name, (med, p90, cpu) in timings(5 if quick else 40).items():
        fig.update({f"{name}_median_ms": med, f"{name}_p90_ms": p90, f"{name}_cpu_ms": cpu})
    share = cpu_share(3.0 if quick else 10.0)
    rates: dict[str, float] = share["rates_hz"]  # type: ignore[assignment]
    fig["cpu_share_of_one_core"] = float(share["cpu_share_of_one_core"])  # type: ignore[arg-type]
    fig["lidar_rate_hz"] = sum(v for k, v in rates.items() if "/sensor/lidar/" in k)
    fig["odom_rate_hz"] = sum(v for k, v in rates.items() if k.endswith("/odom"))
    fig["camera_image_rate_hz"] = sum(v for k, v in rates.items() if "/sensor/camera/" in k and k.endswith("/image"))
    return fig


BENCHMARK = Benchmark("sim", "simulator rendering per frame, CPU share at nominal rates", FIGURES, {}, run)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.bench.sim", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=40, help="frames to time (0: skip)")
    parser.add_argument("--cpu-seconds", type=float, default=10.0, help="CPU measurement window (0: skip)")
    args = parser.parse_args(argv)
    if args.frames > 0:
        for name, (med, p90, cpu) in timings(args.frames).items():
            sys.stdout.write(f"{name:24s} median {med:6.1f} ms   p90 {p90:6.1f} ms   cpu {cpu:6.1f} ms\n")
    if args.cpu_seconds > 0:
        sys.stdout.write(json.dumps(cpu_share(args.cpu_seconds)) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
