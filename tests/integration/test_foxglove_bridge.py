"""The Foxglove bridge against a client written here from the protocol specification (tools/foxglove_client.py,
``websockets`` only, not the SDK): the fused map a Foxglove client decodes, with the protobuf class built
from the advertised schema, equals the fuser's own ``GET /maps/fused`` cell for cell (an asymmetric marker
catches a transpose or a flip); the fuser's tunables as parameters, read-only without the REST token and
set through the fuser's own validation with it; a bad payload counted, the next good one through.

The fuser runs in-process on a real socket (the bridge forwards parameter sets to it over HTTP), fed a
known elevation map; the bridge runs in-process with its WebSocket server on a free loopback port.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Literal

import httpx
import numpy as np
import pytest
import zenoh

pytest.importorskip("foxglove", reason="the Foxglove bridge needs foxglove-sdk (pip install 'tta[foxglove]')")
pytest.importorskip("websockets", reason="the protocol test client needs websockets (in the test extra)")

import uvicorn  # noqa: E402

from common import keys  # noqa: E402
from common import layers as L  # noqa: E402
from common.foxglove.convert import grid_layers  # noqa: E402
from common.messages import GridMap, Health, PointCloud, decode, encode  # noqa: E402
from common.preview import DEFAULT_LAYERS as DEFAULT_PREVIEW_LAYERS  # noqa: E402
from common.transport import MSGPACK, open_session  # noqa: E402
from services.foxglove.service import FoxgloveBridge  # noqa: E402
from services.foxglove.settings import DISPLAY_LAYERS, FoxgloveParams, FoxgloveSettings  # noqa: E402
from services.fuser.main import build_app  # noqa: E402
from services.fuser.settings import FuserParams, FuserSettings  # noqa: E402
from tests.conftest import wait_for, zenoh_settings  # noqa: E402
from tools.foxglove_client import FoxgloveClient  # noqa: E402
from tools.launch import free_port  # noqa: E402

TOKEN = "foxglove-test-token"
DEADLINE_S = 30.0
NX, NY, RES, ORIGIN = 40, 30, 0.1, (-1.0, -2.0)
#: The marker: a 0.6 m step (above the 0.15 m critical step: T_g = 0) at one cell off every axis of symmetry,
#: a slope of 10 deg in one other, and an unknown cell at a third.
STEP_CELL, SLOPE_CELL, NAN_CELL = (27, 7), (4, 22), (12, 3)


def elevation_map() -> GridMap:
    shape = (NX, NY)

    def layer(v: float) -> np.ndarray:
        a = np.full(shape, v, np.float32)
        a[NAN_CELL] = np.nan
        return a

    elev = (np.arange(NX * NY, dtype=np.float32).reshape(shape) * 1e-4).astype(np.float32)
    elev[NAN_CELL] = np.nan
    step, slope = layer(0.01), layer(2.0)
    step[STEP_CELL], slope[SLOPE_CELL] = 0.6, 10.0
    return GridMap(stamp_ns=time.time_ns(), frame_id="odom", resolution=RES, origin=ORIGIN, shape=shape,
                   robot_xy=(0.5, -0.5), seq=1,
                   layers={L.ELEVATION: elev, L.SLOPE_DEG: slope, L.STEP_M: step, L.ROUGHNESS_M: layer(0.005)})


def cloud(n: int, stamp_ns: int) -> PointCloud:
    pts = np.stack([np.linspace(1.0, 5.0, n), np.linspace(-1.0, 1.0, n), np.zeros(n)], axis=1).astype(np.float32)
    return PointCloud(stamp_ns=stamp_ns, frame_id="lidar_front", sensor="front", kind="lidar", points=pts,
                      intensity=None, T_odom_sensor=np.eye(4), pose_cov=None)


@pytest.fixture
def fuser_url(router_endpoint: str, tmp_path: Path) -> Iterator[str]:
    """The fuser with its REST API on a real loopback port."""
    port = free_port()
    s = FuserSettings(zenoh=zenoh_settings(router_endpoint), api_token=TOKEN, health_period_s=0.2,
                      http={"port": port}, fuser=FuserParams(state_path=tmp_path / "tunables.json"))
    srv = uvicorn.Server(uvicorn.Config(build_app(s), host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    try:
        wait_for(lambda: srv.started, DEADLINE_S, what="the fuser's API listening")
        yield f"http://127.0.0.1:{port}"
    finally:
        srv.should_exit = True
        thread.join(timeout=20.0)


BridgeFactory = Callable[..., FoxgloveBridge]


@pytest.fixture
def bridge(router_endpoint: str, fuser_url: str) -> Iterator[BridgeFactory]:
    """Factory of bridges (each its own Zenoh session and WebSocket server on a free port); stopped at teardown."""
    made: list[tuple[FoxgloveBridge, zenoh.Session]] = []

    def make(**params: object) -> FoxgloveBridge:
        s = FoxgloveSettings(zenoh=zenoh_settings(router_endpoint), health_period_s=0.2,
                             foxglove=FoxgloveParams(port=0, fuser_url=fuser_url, **params))
        session = open_session(s.zenoh)
        b = FoxgloveBridge(session, s)
        b.start()
        made.append((b, session))
        return b

    yield make
    for b, session in made:
        b.stop()
        session.close()


def connect(b: FoxgloveBridge, transport: Literal["websockets", "socket"] = "websockets") -> FoxgloveClient:
    return FoxgloveClient(f"ws://127.0.0.1:{b.port}", timeout_s=DEADLINE_S, transport=transport)


def put(session: zenoh.Session, key: str, payload: bytes) -> None:
    session.put(key, payload, encoding=MSGPACK)


def fuser_config(url: str) -> dict[str, object]:
    r = httpx.get(f"{url}/config", timeout=10.0)
    r.raise_for_status()
    out: dict[str, object] = r.json()
    return out


# ----------------------------------------------------------------------------------------------- the map


@pytest.mark.parametrize(("layers", "transport"), [("default", "websockets"), (None, "socket")])
def test_fused_grid_equals_the_rest_map_cell_for_cell(bridge: BridgeFactory, fuser_url: str,
                                                       client: Callable[[], zenoh.Session], layers: str | None,
                                                       transport: Literal["websockets", "socket"]) -> None:
    """With the default display layers, and with every layer (``layers: null``, over the benchmark's
    socket client: a 2.7 MB frame)."""
    b = bridge() if layers == "default" else bridge(layers=None)
    pub = client()
    with connect(b, transport) as fc:
        assert fc.ws.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
        ch = fc.channel("/tta/map/fused")
        assert (ch["encoding"], ch["schemaName"], ch.get("schemaEncoding")) == ("protobuf", "foxglove.Grid",
                                                                                 "protobuf")
        sub = fc.subscribe("/tta/map/fused")
        wait_for(lambda: b.wanted("/tta/map/fused"), DEADLINE_S, what="the bridge to see the subscription")
        elev = elevation_map()
        put(pub, keys.map_key("robot", "elevation"), encode(elev))
        msg = fc.next_message(sub)
        grid_cls = fc.message_class("/tta/map/fused")
        g = grid_cls.FromString(msg.payload)
        got = grid_layers(g)  # a Grid built from the advertised schema
        assert msg.log_time_ns == elev.stamp_ns == got.stamp_ns
        r = httpx.get(f"{fuser_url}/maps/fused", timeout=10.0)
        assert r.status_code == 200, r.text
        ref = decode(r.content, GridMap)
    assert ref.stamp_ns == got.stamp_ns
    assert got.shape == ref.shape == (NX, NY) and got.resolution == pytest.approx(ref.resolution)
    assert got.origin == pytest.approx(ref.origin) and got.frame_id == ref.frame_id
    expected = sorted(ref.layers) if layers is None else sorted(set(DISPLAY_LAYERS) & set(ref.layers))
    assert sorted(got.layers) == expected and L.T_FUSED in expected and L.CLASS_ID in expected
    for name in expected:
        np.testing.assert_array_equal(got.layers[name], ref.layers[name], err_msg=name)  # NaN where NaN, bit for bit
        assert got.layers[name].dtype == ref.layers[name].dtype, name
    for t in (got.layers[L.T_FUSED], got.layers[L.T_GEOMETRIC]):
        assert t[STEP_CELL] == 0.0 and np.isnan(t[NAN_CELL])  # the marker where it was put, not transposed
        ix, iy = STEP_CELL
        assert t[iy, ix] > 0.0 and t[NX - 1 - ix, iy] > 0.0 and t[ix, NY - 1 - iy] > 0.0  # transposed, flipped: not
    if layers is None:
        assert got.layers[L.SLOPE_DEG][SLOPE_CELL] == 10.0 and got.layers[L.STEP_M][STEP_CELL] == pytest.approx(0.6)


def test_a_remote_bridge_shows_the_preview_and_pulls_no_full_streams(
        bridge: BridgeFactory, fuser_url: str, client: Callable[[], zenoh.Session]) -> None:
    """``link: remote``: the fused grid comes from map/fused/preview (its layers, within their
    quantisation of the REST map at the same stamp), and the bridge subscribes to no full-size stream."""
    b = bridge(link="remote")
    pub = client()
    with connect(b) as fc:
        sub = fc.subscribe("/tta/map/fused")
        wait_for(lambda: b.wanted("/tta/map/fused"), DEADLINE_S, what="the bridge to see the subscription")
        elev = elevation_map()
        put(pub, keys.map_key("robot", "elevation"), encode(elev))
        got = grid_layers(fc.message_class("/tta/map/fused").FromString(fc.next_message(sub).payload))
        ref = decode(httpx.get(f"{fuser_url}/maps/fused", timeout=10.0).content, GridMap)
    assert got.stamp_ns == ref.stamp_ns and got.shape == ref.shape and got.origin == pytest.approx(ref.origin)
    assert sorted(got.layers) == sorted(DEFAULT_PREVIEW_LAYERS)
    t, t_ref = got.layers[L.T_FUSED], ref.layers[L.T_FUSED]
    np.testing.assert_array_equal(np.isnan(t), np.isnan(t_ref))
    ok = np.isfinite(t_ref)
    assert np.abs(t[ok] - t_ref[ok]).max() <= 1 / 508 + 1e-7 and t[STEP_CELL] == 0.0 and np.isnan(t[NAN_CELL])
    np.testing.assert_array_equal(got.layers[L.CLASS_ID], ref.layers[L.CLASS_ID])
    inputs = {inbox.keyexpr for inbox, _ in b.inputs}
    assert inputs == {keys.map_preview("robot", "fused"), keys.odom("robot"), keys.all_health("robot")}


# ----------------------------------------------------------------------------------------- parameters


def test_parameters_are_read_only_without_the_token(bridge: BridgeFactory, fuser_url: str) -> None:
    b = bridge()
    before = fuser_config(fuser_url)
    with connect(b) as fc:
        values = fc.wait(lambda: fc.get_parameters([], f"get-{time.monotonic_ns()}"), "the tunables as parameters")
        assert values["fusion.mode"] == "weighted_mean"
        assert values["traversability.slope_critical_deg"] == pytest.approx(30.0)
        assert values["class_scores.mud"] == pytest.approx(0.2)
        answer = fc.set_parameters({"fusion.mode": "min"}, "set-1")
        assert answer == {"fusion.mode": "weighted_mean"}  # unchanged
        status = fc.wait(lambda: next((s for s in fc.statuses if "read-only" in s["message"]), None),
                         "a status message saying why")
        assert status["level"] == 2 and "fusion.mode" in status["message"]
    assert b.counters.get("params.refused.read_only") == 1 and b.counters.get("params.applied") == 0
    assert fuser_config(fuser_url) == before


def test_a_set_goes_through_the_fusers_validation_with_the_token(bridge: BridgeFactory, fuser_url: str) -> None:
    b = bridge(rest_token=TOKEN)
    v0 = fuser_config(fuser_url)["version"]
    assert isinstance(v0, int)
    with connect(b) as fc:
        fc.wait(lambda: fc.get_parameters(["fusion.mode"], f"get-{time.monotonic_ns()}"), "the tunables")
        assert fc.set_parameters({"fusion.mode": "min", "traversability.slope_critical_deg": 25.0}, "set-ok") == {
            "fusion.mode": "min", "traversability.slope_critical_deg": 25.0}
        after = fuser_config(fuser_url)
        assert after["version"] == v0 + 1
        assert after["body"]["fusion"]["mode"] == "min"
        assert after["body"]["traversability"]["slope_critical_deg"] == 25.0

        # A value the fuser refuses: the same message as a direct PATCH gets, and nothing changes.
        for bad in ({"traversability.slope_critical_deg": 100.0}, {"fusion.w_geometric": 0.7},
                    {"fusion.mode": "average"}):
            name, value = next(iter(bad.items()))
            section, leaf = name.split(".")
            direct = httpx.patch(f"{fuser_url}/config", json={section: {leaf: value}}, timeout=10.0,
                                 headers={"Authorization": f"Bearer {TOKEN}"})
            assert direct.status_code == 422
            fuser_msg = direct.json()["detail"][0]["msg"]
            n = len(fc.statuses)
            answer = fc.set_parameters(bad, f"set-bad-{name}")
            assert answer[name] == after["body"][section][leaf]  # the value held, unchanged
            status = fc.wait(lambda n=n: next((s for s in fc.statuses[n:] if s["level"] == 2), None),
                             f"the refusal of {bad}")
            assert fuser_msg in status["message"] and name.split(".")[1] in status["message"], status
            assert fuser_config(fuser_url) == after
        assert b.counters.get("params.refused.invalid") == 3 and b.counters.get("params.applied") == 1
        # Unknown names are refused by the bridge before the fuser sees them.
        assert fc.set_parameters({"fusion.nonsense": 1.0}, "set-unknown") == {}
        assert b.counters.get("params.refused.unknown") == 1
    assert fuser_config(fuser_url) == after


# ------------------------------------------------------------------------------------ the other streams


def test_cameras_classes_frames_and_health_reach_a_client(bridge: BridgeFactory,
                                                          client: Callable[[], zenoh.Session]) -> None:
    import cv2

    from common.geometry import R_BODY_OPTICAL, translation
    from common.messages import Image, Odometry, SemanticImage

    b = bridge(camera_hz=100.0)
    pub = client()
    K = np.array([[100.0, 0, 40], [0, 100.0, 30], [0, 0, 1]])
    pose = translation(1.0, 2.0, 0.0)
    cam = pose @ translation(0.3, 0.0, 0.6) @ R_BODY_OPTICAL
    rgb = np.zeros((60, 80, 3), np.uint8)
    rgb[:, :40, 0] = 255  # red left half: a flip or a BGR mix-up shows
    classes = np.full((60, 80), 8, np.uint8)

    def put_all(stamp: int) -> None:
        put(pub, keys.odom("robot"), encode(Odometry(stamp_ns=stamp, frame_id="odom", T_odom_base=pose)))
        put(pub, keys.camera_image("robot", "front"), encode(Image(
            stamp_ns=stamp, frame_id="camera_front", camera="front", rgb=rgb, K=K, dist=np.zeros(5),
            T_odom_camera=cam)))
        put(pub, keys.semantic("robot", "front"), encode(SemanticImage(
            stamp_ns=stamp, frame_id="camera_front", camera="front", classes=classes, K=K, dist=np.zeros(5),
            T_odom_camera=cam, model="test", tier="sparse", density=0.0, latency_ms=1.0)))

    with connect(b) as fc:
        put_all(10)
        topics = ("/tta/sensor/camera/front/image", "/tta/semantic/front", "/tf", "/tta/health")
        subs = {t: fc.subscribe(t) for t in topics}
        wait_for(lambda: all(b.wanted(t) for t in topics), DEADLINE_S, what="the subscriptions seen")
        stamp = 11

        def more() -> bool:  # each stream once more; TF edges come with the odometry and the first image
            nonlocal stamp
            stamp += 1
            put_all(stamp)
            fc.poll(0.2)
            frames = {t.child_frame_id for m in fc.messages if m.subscription_id == subs["/tf"]
                      for t in fc.message_class("/tf").FromString(m.payload).transforms}
            return {"base", "camera_front"} <= frames and all(fc.count(subs[t]) for t in topics)

        wait_for(more, DEADLINE_S, interval_s=0.0, what="every stream at the client")
        img = fc.message_class(topics[0]).FromString(fc.next_message(subs[topics[0]]).payload)
        assert img.format == "jpeg" and img.frame_id == "camera_front"
        bgr = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
        assert bgr.shape == (60, 80, 3) and bgr[30, 10, 2] > 200 and bgr[30, 70, 2] < 50  # red on the left
        sem = fc.message_class(topics[1]).FromString(fc.next_message(subs[topics[1]]).payload)
        assert sem.format == "png"
        log = fc.message_class("/tta/health").FromString(fc.next_message(subs["/tta/health"]).payload)
        assert log.name.startswith("tta.") and log.message
    assert b.counters.get("rejected") == 0


# --------------------------------------------------------------------------------------- bad payloads


def test_a_bad_payload_is_counted_and_the_next_good_one_goes_through(bridge: BridgeFactory,
                                                                      client: Callable[[], zenoh.Session]) -> None:
    b = bridge(max_points=50)
    pub = client()
    key = keys.lidar("robot", "front")
    topic = "/tta/sensor/lidar/front"
    with connect(b) as fc:
        put(pub, key, encode(cloud(500, 1)))  # the first one advertises the channel
        sub = fc.subscribe(topic)
        assert b.counters.get("received") >= 1 and b.counters.get("published.lidar") == 0  # nobody listened: not
        wait_for(lambda: b.wanted(topic), DEADLINE_S, what="the bridge to see the subscription")
        put(pub, key, encode(cloud(500, 2)))
        fc.next_message(sub)
        n = fc.count(sub)
        rejected = b.counters.get("rejected")
        put(pub, key, b"\x93\x01\x02")  # msgpack, but no map
        wait_for(lambda: b.counters.get("rejected") > rejected, DEADLINE_S, what="the bad payload rejected")
        put(pub, key, encode(Health(stamp_ns=5, frame_id="", service="mapper", status="ok", sensors={},
                                    counters={}, config_version=0, detail="")))  # a good message of the wrong type
        wait_for(lambda: b.counters.get("rejected.schema") > 0, DEADLINE_S, what="the wrong type rejected")
        put(pub, key, encode(cloud(500, 1000)))
        m = fc.next_message(sub, after=n)
        pc = fc.message_class(topic).FromString(m.payload)
        assert m.log_time_ns == 1000 and pc.point_stride == 12
        assert len(pc.data) == 50 * 12  # decimated to max_points
    assert b.counters.get("rejected.msgpack") + b.counters.get("rejected.schema") >= 2
    assert b.counters.get("rejected.internal") == 0


# -------------------------------------------------------------------------------------------- the bench


def test_bench_foxglove_quick_prints_every_figure() -> None:
    """``tta bench foxglove --quick`` runs the bridge process with one client and prints the table and the JSON
    (speed itself is not asserted here: the machine may be loaded)."""
    import json
    import subprocess
    import sys

    from tests.conftest import REPO

    out = subprocess.run([sys.executable, "-m", "tta.cli", "bench", "foxglove", "--quick"], cwd=REPO,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    fig = json.loads(out.stdout.strip().splitlines()[-1])
    assert fig["bench"] == "foxglove" and fig["maps_received"] > 0
    for k in ("bridge_latency_p50_ms", "reference_zenoh_latency_p50_ms", "in_bridge_p50_ms", "cpu_cores",
              "reference_cpu_cores_no_client", "client_mb_per_s"):
        assert fig[k] > 0, k
    assert fig["bridge_latency_p50_ms"] > fig["added_latency_p50_ms"]
    assert any(line.startswith("added_latency_p50_ms ") for line in out.stdout.splitlines())  # the table
