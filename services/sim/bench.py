"""``python -m services.sim.bench``: how fast the simulator renders, and its CPU share at nominal rates.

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
import socket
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
from common.transport import open_session
from services.sim.lidar import lidar_scan
from services.sim.rig import Capture, Rig
from services.sim.settings import SimParams


def _median_ms(fn: Callable[[int], object], n: int) -> tuple[float, float, float]:
    """Median and 90th percentile of the wall time, and median of this thread's CPU time [ms]."""
    wall, cpu = [], []
    for i in range(n):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn(i)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    ms = 1000 * np.asarray(wall)
    return float(np.median(ms)), float(np.percentile(ms, 90)), 1000 * float(np.median(cpu))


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
        "lidar_scan": _median_ms(scan, n),
        "camera_frame": _median_ms(lambda i: rig.frame("front", capture(i)), n),
        "cloud_message_encoded": _median_ms(lambda i: encode(rig.cloud(capture(i))), n),
        "image_message_encoded": _median_ms(lambda i: encode(rig.image("front", capture(i))), n),
        "stereo_pair_encoded": _median_ms(lambda i: encode(rig.stereo("front", capture(i))), n),
    }


def _cpu_ticks(pid: int) -> int:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])  # utime + stime [clock ticks]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_share(seconds: float, warmup_s: float = 3.0) -> dict[str, object]:
    """Run ``python -m services.sim`` against a loopback router; its CPU share and message rates."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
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
            c0, t0 = _cpu_ticks(proc.pid), time.monotonic()
            time.sleep(seconds)
            c1, t1 = _cpu_ticks(proc.pid), time.monotonic()
            with lock:
                rates = {k: round(v / (t1 - t0), 2) for k, v in sorted(counts.items())}
        finally:
            proc.terminate()
            proc.wait(timeout=10)
            sub.undeclare()  # type: ignore[no-untyped-call]
    share = (c1 - c0) / os.sysconf("SC_CLK_TCK") / (t1 - t0)
    return {"cpu_share_of_one_core": round(share, 3), "seconds": round(t1 - t0, 2), "rates_hz": rates}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.sim.bench", description=__doc__,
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
