"""``tta bench foxglove``: the Foxglove bridge (``python -m services.foxglove``, its own process) at the
simulator's nominal rates: a VLP-16-size cloud (~29k points) and odometry at 10 Hz, three 320x240
cameras and their class images at 3 Hz each, a 200 x 200-cell fused map of every layer at 10 Hz (the
fuser's rate: one per elevation map), health at 1 Hz per service; one client (tools/foxglove_client.py,
the protocol written from the specification, over tools/ws_socket.py: frames read in its own thread, straight
into one buffer) subscribed to every topic.

Latency: for each fused map, when the client has its Grid minus when a plain Zenoh subscriber in the same
process has the map (the reference, measured in the same run): what the bridge adds to the cloud -> fused
path. CPU: the bridge process's CPU seconds per wall second, with the client subscribed and, as the
reference, with no client (nothing is converted then). Medians over the run (10 s, 3 s with ``--quick``).
"""

from __future__ import annotations

import json
import multiprocessing
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import zenoh

from common import keys
from common import layers as L
from common.geometry import R_BODY_OPTICAL, translation
from common.messages import GridMap, Health, Image, Odometry, PointCloud, SemanticImage, encode
from common.settings import ZenohSettings
from common.transport import MSGPACK, open_session
from tools.bench.base import Benchmark
from tools.bench.sim import cpu_ticks
from tools.launch import free_port

ROBOT = "bench"
CAMERAS = ("front", "right", "rear")
LIDAR_HZ, CAMERA_HZ, MAP_HZ = 10.0, 3.0, 10.0
MAP_CELLS = 200
REPO = Path(__file__).resolve().parents[2]

FIGURES = {
    "added_latency_p50_ms": "what the bridge adds to a fused map: client has the Grid - Zenoh subscriber has the "
                            "map, median [ms]",
    "added_latency_p90_ms": "the same, p90 [ms]",
    "bridge_latency_p50_ms": "stamp (then encode, put) -> client has the Grid, median [ms]",
    "reference_zenoh_latency_p50_ms": "reference: stamp -> a plain Zenoh subscriber has the map, median [ms]",
    "in_bridge_p50_ms": "of which in the bridge: Zenoh arrival -> Grid handed to the WebSocket server, median of "
                        "the last 200 [ms]",
    "cpu_cores": "bridge process CPU seconds per wall second, one client subscribed to every topic",
    "reference_cpu_cores_no_client": "reference: the same with no client (nothing converted)",
    "maps_received": "fused maps the client received in the window",
    "client_mb_per_s": "bytes the client received per second [MB/s]",
}
TARGETS = {"added_latency_p50_ms": 5.0, "cpu_cores": 0.3}


def _inputs(rng: np.random.Generator) -> dict[str, object]:
    from tools.bench.mapper import vlp16_scan

    pts = vlp16_scan(rng)
    shape = (MAP_CELLS, MAP_CELLS)
    layers = {n: rng.random(shape, dtype=np.float32) for n in L.ALL if n != L.CLASS_ID}
    layers[L.CLASS_ID] = rng.integers(0, 13, shape).astype(np.uint8)
    K = np.array([[200.0, 0, 160], [0, 200.0, 120], [0, 0, 1]])
    cam = translation(0.3, 0.0, 0.6) @ R_BODY_OPTICAL
    return {"points": pts, "layers": layers, "K": K, "cam": cam,
            "rgb": rng.integers(0, 255, (240, 320, 3), dtype=np.uint8),
            "classes": rng.integers(0, 13, (240, 320)).astype(np.uint8)}


def source(endpoint: str, seconds: float) -> None:
    """Publish the nominal streams for ``seconds`` (run in its own process, so that its encoding does not
    compete with the client for a GIL); every message is stamped with the wall clock just before it is encoded."""
    d, r = _inputs(np.random.default_rng(0)), ROBOT
    with open_session(ZenohSettings(mode="client", connect=[endpoint])) as session:
        names = [keys.lidar(r, "velodyne"), keys.odom(r), keys.map_key(r, "fused"),
                 *[keys.camera_image(r, c) for c in CAMERAS], *[keys.semantic(r, c) for c in CAMERAS],
                 *[keys.health(r, s) for s in keys.SERVICES]]
        pubs = {k: session.declare_publisher(k, encoding=MSGPACK) for k in names}
        t0 = time.monotonic()
        next_s = {"lidar": t0, "camera": t0, "map": t0 + 0.05, "health": t0}
        seq = 0
        while time.monotonic() - t0 < seconds:
            now = time.monotonic()
            if now >= next_s["lidar"]:
                next_s["lidar"] += 1 / LIDAR_HZ
                pose = translation(0.01 * (now - t0), 0.0, 0.0)
                pubs[keys.odom(r)].put(encode(Odometry(stamp_ns=time.time_ns(), frame_id="odom", T_odom_base=pose)))
                pubs[keys.lidar(r, "velodyne")].put(encode(PointCloud(
                    stamp_ns=time.time_ns(), frame_id="velodyne", sensor="velodyne", kind="lidar",
                    points=d["points"], T_odom_sensor=pose @ translation(0.0, 0.0, 0.8))))  # type: ignore[arg-type]
            if now >= next_s["camera"]:
                next_s["camera"] += 1 / CAMERA_HZ
                for c in CAMERAS:
                    pubs[keys.camera_image(r, c)].put(encode(Image(
                        stamp_ns=time.time_ns(), frame_id=f"camera_{c}", camera=c, rgb=d["rgb"],  # type: ignore[arg-type]
                        K=d["K"], dist=np.zeros(5), T_odom_camera=d["cam"])))  # type: ignore[arg-type]
                    pubs[keys.semantic(r, c)].put(encode(SemanticImage(
                        stamp_ns=time.time_ns(), frame_id=f"camera_{c}", camera=c, classes=d["classes"],  # type: ignore[arg-type]
                        K=d["K"], dist=np.zeros(5), T_odom_camera=d["cam"], model="bench",  # type: ignore[arg-type]
                        tier="sparse", density=0.0, latency_ms=1.0)))
            if now >= next_s["map"]:
                next_s["map"] += 1 / MAP_HZ
                seq += 1
                stamp = time.time_ns()
                # the stamp also as the sample's attachment: the reference subscriber reads 8 bytes, rather
                # than copying and unpacking 2.6 MB in the measuring process just when the client's frame comes
                pubs[keys.map_key(r, "fused")].put(encode(GridMap(
                    stamp_ns=stamp, frame_id="odom", resolution=0.05, origin=(-5.0, -5.0),
                    shape=(MAP_CELLS, MAP_CELLS), robot_xy=(0.0, 0.0), seq=seq, layers=d["layers"])),  # type: ignore[arg-type]
                    attachment=stamp.to_bytes(8, "little"))
            if now >= next_s["health"]:
                next_s["health"] += 1.0
                for sv in keys.SERVICES:
                    pubs[keys.health(r, sv)].put(encode(Health(stamp_ns=time.time_ns(), frame_id="", service=sv,
                                                               status="ok", sensors={}, counters={}, config_version=1)))
            time.sleep(max(0.0, min(next_s.values()) - time.monotonic()))
        for pub in pubs.values():
            pub.undeclare()


def _cpu(pid: int, seconds: float) -> float:
    c0, t0 = cpu_ticks(pid), time.monotonic()
    time.sleep(seconds)  # a measurement window, it synchronises nothing
    return (cpu_ticks(pid) - c0) / os.sysconf("SC_CLK_TCK") / (time.monotonic() - t0)


def run(quick: bool = False) -> dict[str, float]:
    from tools.foxglove_client import FoxgloveClient

    window_s = 3.0 if quick else 10.0
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    ws_port, http_port = free_port(), free_port()
    env = {**os.environ, "TTA_ZENOH__CONNECT": json.dumps([endpoint]), "TTA_ROBOT": ROBOT,
           "TTA_HTTP__PORT": str(http_port), "TTA_FOXGLOVE__PORT": str(ws_port), "TTA_LOG_LEVEL": "warning"}
    zenoh_recv: dict[int, int] = {}
    lock = threading.Lock()

    def on_map(sample: zenoh.Sample) -> None:
        t = time.time_ns()  # the reference is the arrival
        if sample.attachment is None:
            return
        with lock:
            zenoh_recv[int.from_bytes(sample.attachment.to_bytes(), "little")] = t

    with (open_session(ZenohSettings(mode="router", listen=[endpoint], connect=[])),
          open_session(ZenohSettings(mode="client", connect=[endpoint])) as session):
        sub = session.declare_subscriber(keys.map_key(ROBOT, "fused"), on_map)
        proc = subprocess.Popen([sys.executable, "-m", "services.foxglove"], env=env, cwd=REPO)
        src = multiprocessing.get_context("spawn").Process(target=source, args=(endpoint, 2 * window_s + 60.0),
                                                            daemon=True)
        try:
            deadline = time.monotonic() + 60.0
            client: FoxgloveClient | None = None
            while client is None:
                try:
                    client = FoxgloveClient(f"ws://127.0.0.1:{ws_port}", timeout_s=30.0)
                except OSError:
                    if time.monotonic() > deadline or proc.poll() is not None:
                        raise
                    time.sleep(0.2)
            src.start()
            # Every topic advertised (clouds and images appear with their first message), then no client.
            topics = ["/tta/map/fused", "/tf", "/tta/health", "/tta/sensor/lidar/velodyne",
                      *[f"/tta/sensor/camera/{c}/image" for c in CAMERAS], *[f"/tta/semantic/{c}" for c in CAMERAS]]
            for t in topics:
                client.channel(t)
            client.close()
            time.sleep(1.0)  # let the bridge see the client gone
            idle_cpu = _cpu(proc.pid, window_s)
            client = FoxgloveClient(f"ws://127.0.0.1:{ws_port}", timeout_s=30.0, transport="socket")
            subs = {t: client.subscribe(t) for t in topics}
            client.next_message(subs["/tta/map/fused"])
            first = len(client.messages)
            c0, t0 = cpu_ticks(proc.pid), time.monotonic()
            while time.monotonic() - t0 < window_s:
                client.poll(0.05)
            cpu = (cpu_ticks(proc.pid) - c0) / os.sysconf("SC_CLK_TCK") / (time.monotonic() - t0)
            got = client.messages[first:]
            client.close()
            info = httpx.get(f"http://127.0.0.1:{http_port}/health", timeout=10.0).json().get("info") or {}
        finally:
            src.terminate()
            src.join(timeout=20)
            proc.terminate()
            proc.wait(timeout=20)
            sub.undeclare()
    maps = [m for m in got if m.subscription_id == subs["/tta/map/fused"]]
    added, bridge, ref = [], [], []
    with lock:
        for m in maps:
            z = zenoh_recv.get(m.log_time_ns)
            if z is None:
                continue
            added.append((m.t_recv_ns - z) / 1e6)
            bridge.append((m.t_recv_ns - m.log_time_ns) / 1e6)
            ref.append((z - m.log_time_ns) / 1e6)
    if not added:
        raise RuntimeError("no fused map reached the client")
    span = max(got[-1].t_recv - got[0].t_recv, 1e-9) if len(got) > 1 else window_s
    return {"added_latency_p50_ms": float(np.median(added)), "added_latency_p90_ms": float(np.percentile(added, 90)),
            "bridge_latency_p50_ms": float(np.median(bridge)), "reference_zenoh_latency_p50_ms": float(np.median(ref)),
            "in_bridge_p50_ms": float(info.get("map_in_bridge_p50_ms", float("nan"))),
            "cpu_cores": cpu, "reference_cpu_cores_no_client": idle_cpu, "maps_received": float(len(maps)),
            "client_mb_per_s": sum(len(m.payload) for m in got) / span / 1e6}


BENCHMARK = Benchmark("foxglove", "Foxglove bridge at nominal rates: latency added to the fused map, CPU per wall s",
                      FIGURES, TARGETS, run)
