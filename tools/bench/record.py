"""``tta bench record``: what ``tta record`` takes in from the simulator at its nominal rates, and what it costs.

An in-process Zenoh router on a free loopback port, ``python -m services.sim`` with its default settings
(LiDAR and odometry 10 Hz, three cameras at 3 Hz each, RGB + depth), then ``python -m tools.record``
for N seconds (20; ``--quick`` 3), once with the Foxglove channels and once with ``--no-foxglove``;
then the whole system (``tta up``, simulator on, default map) recorded with the defaults for 60 s
(``--quick`` 5): everything it publishes, maps included, with the drops and the queue's peak.
Per key, from the file read back: messages/s and raw msgpack bytes/s, the median over the whole
seconds of log time; the recorder's drops (its own count) and its CPU (process CPU seconds per wall
second, from /proc/<pid>/stat each second, median), and the file's size per second of recording.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from common import keys
from common.settings import ZenohSettings
from common.timing import median
from common.transport import open_session
from tools.bench.base import Benchmark
from tools.bench.fuser import wait_for_fused
from tools.bench.sim import cpu_ticks
from tools.launch import free_port, start_system
from tools.record import MSGPACK, read_messages

#: The simulator's default streams: figure prefix -> key.
STREAMS = {
    "odom": keys.odom("robot"),
    "lidar_front": keys.lidar("robot", "front"),
    **{f"camera_{c}_image": keys.camera_image("robot", c) for c in ("front", "right", "rear")},
}


def per_second(times_ns: list[int], sizes: list[int], t0_ns: int, seconds: int) -> tuple[float, float]:
    """Median messages/s and bytes/s over the whole seconds [t0, t0 + seconds) of log time."""
    n, b = [0] * seconds, [0] * seconds
    for t, s in zip(times_ns, sizes, strict=True):
        i = (t - t0_ns) // 1_000_000_000
        if 0 <= i < seconds:
            n[i] += 1
            b[i] += s
    return (median([float(x) for x in n]), median([float(x) for x in b])) if seconds else (0.0, 0.0)


def record_once(endpoint: str, seconds: float, foxglove: bool, out: Path) -> dict[str, float]:
    """One recording of ``seconds``: per-key rates from the file, the recorder's CPU and drops."""
    args = [sys.executable, "-m", "tools.record", str(out), "--router", endpoint, "--duration", str(seconds),
            "--json", *([] if foxglove else ["--no-foxglove"])]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "TTA_LOG_LEVEL": "warning"})
    assert proc.stderr is not None and proc.stdout is not None
    proc.stderr.readline()  # "recording ...": subscribed
    tick = os.sysconf("SC_CLK_TCK")
    shares: list[float] = []
    c0, t0 = cpu_ticks(proc.pid), time.monotonic()
    while proc.poll() is None:
        time.sleep(1.0)  # a sampling period, it synchronises nothing
        try:
            c1, t1 = cpu_ticks(proc.pid), time.monotonic()
        except (OSError, IndexError):  # the process has just ended
            break
        if proc.poll() is None:
            shares.append((c1 - c0) / tick / (t1 - t0))
        c0, t0 = c1, t1
    stdout, stderr = proc.communicate(timeout=120)
    if proc.returncode != 0:
        raise RuntimeError(f"tools.record failed: {stderr[-2000:]}")
    report = json.loads(stdout.strip().splitlines()[-1])
    times: dict[str, list[int]] = defaultdict(list)
    sizes: dict[str, list[int]] = defaultdict(list)
    fox = 0
    for r in read_messages(out, log_time_order=False):
        if r.encoding == MSGPACK:
            times[r.topic].append(r.log_time_ns)
            sizes[r.topic].append(len(r.data))
        else:
            fox += 1
    starts = [min(v) for v in times.values() if v]
    ends = [max(v) for v in times.values() if v]
    first = max(starts) if starts else 0
    whole = int((min(ends) - first) // 1_000_000_000) if starts else 0
    fig: dict[str, float] = {}
    total_n = total_b = 0.0
    for name, key in STREAMS.items():
        n, b = per_second(times.get(key, []), sizes.get(key, []), first, whole)
        fig[f"{name}_msgs_per_s"], fig[f"{name}_bytes_per_s"] = n, b
    for key in times:
        n, b = per_second(times[key], sizes[key], first, whole)
        total_n, total_b = total_n + n, total_b + b
    span_s = (max(ends) - min(starts)) / 1e9 if starts else 0.0
    fig.update({"total_msgs_per_s": total_n, "total_bytes_per_s": total_b,
                "foxglove_msgs_per_s": fox / span_s if span_s > 0 else 0.0,
                "file_bytes_per_s": out.stat().st_size / seconds,
                "recorder_cpu_share": median(shares) if shares else float("nan"),
                "recorder_dropped": float(report["dropped"]),
                "queue_peak_mib": report["queue_peak_bytes"] / 2**20,
                "keys": float(len(times))})
    # means over the recording's span (a whole system has keys at 1 Hz and slower, whose first and last
    # messages leave few whole seconds common to all keys)
    fig["mean_msgs_per_s"] = sum(map(len, times.values())) / span_s if span_s > 0 else 0.0
    fig["mean_bytes_per_s"] = sum(map(sum, sizes.values())) / span_s if span_s > 0 else 0.0
    fig["map_fused_msgs_per_s"] = len(times.get(keys.map_key("robot", "fused"), [])) / span_s if span_s > 0 else 0.0
    return fig


FIGURES = {
    **{f"{name}_{what}": f"{key}: {unit}, median over 1-s windows" for name, key in STREAMS.items()
       for what, unit in (("msgs_per_s", "messages/s"), ("bytes_per_s", "raw msgpack bytes/s"))},
    "total_msgs_per_s": "all keys: messages/s (sum of the per-key medians)",
    "total_bytes_per_s": "all keys: raw msgpack bytes/s (sum of the per-key medians)",
    "foxglove_msgs_per_s": "Foxglove (protobuf) messages written per second",
    "file_bytes_per_s": "MCAP file size per second of recording (zstd chunks, both channel kinds) [B/s]",
    "recorder_cpu_share": "tta record's process CPU seconds per wall second (median of 1-s samples)",
    "recorder_dropped": "messages the recorder dropped (queue full)",
    "keys": "keys recorded",
    "queue_peak_mib": "most received bytes waiting to be written [MiB] (drops start at 512)",
    "no_foxglove_file_bytes_per_s": "--no-foxglove: file size per second [B/s]",
    "no_foxglove_recorder_cpu_share": "--no-foxglove: recorder CPU seconds per wall second (median)",
    "no_foxglove_recorder_dropped": "--no-foxglove: messages dropped",
    **{f"system_{k}": f"whole system (tta up, default 10 m map): {what}" for k, what in (
        ("mean_msgs_per_s", "messages/s of all keys, mean over the recording"),
        ("mean_bytes_per_s", "raw msgpack bytes/s of all keys, mean over the recording"),
        ("map_fused_msgs_per_s", "map/fused messages/s, mean over the recording"),
        ("file_bytes_per_s", "file size per second [B/s]"),
        ("recorder_cpu_share", "recorder CPU seconds per wall second (median)"),
        ("recorder_dropped", "messages the recorder dropped"),
        ("queue_peak_mib", "most received bytes waiting to be written [MiB]"))},
}
TARGETS = {"recorder_dropped": 1.0, "system_recorder_dropped": 1.0}


def run(quick: bool = False) -> dict[str, float]:
    seconds = 3.0 if quick else 20.0
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {**os.environ, "TTA_ZENOH__CONNECT": json.dumps([endpoint]), "TTA_ZENOH__MODE": "client"}
    with (open_session(ZenohSettings(mode="router", listen=[endpoint], connect=[])),
          tempfile.TemporaryDirectory() as tmp):
        sim = subprocess.Popen([sys.executable, "-m", "services.sim", "--log-level", "warning"], env=env)
        try:
            time.sleep(3.0)  # the simulator's warm-up: a steady state is measured, nothing is synchronised
            fig = record_once(endpoint, seconds, True, Path(tmp) / "fox.mcap")
            plain = record_once(endpoint, seconds, False, Path(tmp) / "plain.mcap")
        finally:
            sim.terminate()
            sim.wait(timeout=10)
    fig["no_foxglove_file_bytes_per_s"] = plain["file_bytes_per_s"]
    fig["no_foxglove_recorder_cpu_share"] = plain["recorder_cpu_share"]
    fig["no_foxglove_recorder_dropped"] = plain["recorder_dropped"]
    system = start_system()
    try:
        wait_for_fused(system.api, 120.0)
        with tempfile.TemporaryDirectory() as tmp:
            whole = record_once(system.router, 5.0 if quick else 60.0, True, Path(tmp) / "system.mcap")
    finally:
        system.stop()
    for k in ("mean_msgs_per_s", "mean_bytes_per_s", "map_fused_msgs_per_s", "file_bytes_per_s",
              "recorder_cpu_share", "recorder_dropped", "queue_peak_mib"):
        fig[f"system_{k}"] = whole[k]
    return {k: v for k, v in fig.items() if k in FIGURES}  # record_once's means are for the system run


BENCHMARK = Benchmark("record", "tta record on the simulator at nominal rates, then on the whole system: "
                      "per-key rates, CPU, drops", FIGURES, TARGETS, run)
