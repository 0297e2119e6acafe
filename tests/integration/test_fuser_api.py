"""The fuser end to end: Zenoh in (elevation map, semantic images), fused map out, REST control plane."""

from __future__ import annotations

import errno
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import zenoh
from fastapi.testclient import TestClient

from common import keys
from common import layers as L
from common.geometry import R_BODY_OPTICAL, GridGeometry, rot_y, translation
from common.messages import Config, GridMap, Health, SemanticImage, decode, encode
from common.settings import Tunables
from common.transport import MSGPACK, get_bytes
from services.fuser.main import build_app
from services.fuser.settings import FuserParams, FuserSettings
from tests.conftest import wait_for, zenoh_settings

TOKEN = "test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
GEOM = GridGeometry.centered((0.0, 0.0), (4.0, 4.0), 0.1)


def elevation_map(seq: int, step_m: float = 0.05) -> GridMap:
    """Flat ground with known features: slope 5 deg, step ``step_m``, roughness 0.01 m; one unknown cell."""
    n = GEOM.shape
    elev = np.zeros(n, np.float32)
    elev[0, 0] = np.nan
    def layer(v: float) -> np.ndarray:
        a = np.full(n, v, np.float32)
        a[0, 0] = np.nan
        return a
    return GridMap(stamp_ns=time.time_ns(), frame_id="odom", resolution=GEOM.resolution_m, origin=GEOM.origin_xy_m,
                   shape=GEOM.shape, robot_xy=(0.0, 0.0), seq=seq,
                   layers={L.ELEVATION: elev, L.SLOPE_DEG: layer(5.0), L.STEP_M: layer(step_m),
                           L.ROUGHNESS_M: layer(0.01)})


def camera_pose() -> np.ndarray:
    """Camera 1 m up at the map centre, looking along +x, pitched 45 deg down."""
    return translation(0.0, 0.0, 1.0) @ rot_y(np.radians(45)) @ R_BODY_OPTICAL


def semantic_image(cls: int = 8) -> SemanticImage:
    K = np.array([[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]])
    return SemanticImage(stamp_ns=time.time_ns(), frame_id="camera_front", camera="front",
                         classes=np.full((120, 160), cls, np.uint8), K=K, dist=np.zeros(5),
                         T_odom_camera=camera_pose(), model="test", tier="sparse", density=0.0, latency_ms=1.0)


@pytest.fixture
def settings(router_endpoint: str, tmp_path: Path) -> FuserSettings:
    return FuserSettings(zenoh=zenoh_settings(router_endpoint), api_token=TOKEN, stale_after_s=0.5,
                         health_period_s=0.2, http={"port": 0},
                         fuser=FuserParams(state_path=tmp_path / "tunables.json"))


@pytest.fixture
def api(settings: FuserSettings) -> Iterator[TestClient]:
    with TestClient(build_app(settings)) as c:
        yield c


@pytest.fixture
def pub(client: Callable[[], zenoh.Session]) -> Callable[[str, bytes], None]:
    s = client()
    pubs: dict[str, zenoh.Publisher] = {}

    def put(key: str, payload: bytes) -> None:
        if key not in pubs:
            pubs[key] = s.declare_publisher(key, encoding=MSGPACK)
        pubs[key].put(payload)

    return put


def fused(api: TestClient, min_seq: int = 0) -> GridMap | None:
    r = api.get("/maps/fused")
    if r.status_code != 200:
        return None
    m = decode(r.content, GridMap)
    return m if m.seq >= min_seq else None


def settled(api: TestClient) -> GridMap:
    """The fused map once no more updates are in flight (same seq over 0.3 s)."""
    def same_twice() -> GridMap | None:
        a = fused(api)
        time.sleep(0.3)
        b = fused(api)
        return b if a is not None and b is not None and a.seq == b.seq else None
    return wait_for(same_twice, 5.0, 0.0, "a settled fused map")


def feed_elevation(api: TestClient, pub: Callable[[str, bytes], None], step_m: float = 0.05) -> GridMap:
    before = fused(api)
    seq = before.seq + 1 if before else 1
    def once() -> GridMap | None:
        pub(keys.map_key("robot", "elevation"), encode(elevation_map(seq, step_m)))
        return fused(api, seq)
    return wait_for(once, 10.0, 0.1, "a fused map")


def test_fused_map_from_geometry_alone(api: TestClient, pub: Callable[[str, bytes], None]) -> None:
    m = feed_elevation(api, pub)
    t = m.layers
    # t_slope = 1 - 5/30, t_step = 1 - 0.05/0.15, t_roughness = 1 - 0.01/0.05, equal weights
    expected = ((1 - 5 / 30) + (1 - 0.05 / 0.15) + (1 - 0.01 / 0.05)) / 3
    assert t[L.T_GEOMETRIC][5, 5] == pytest.approx(expected, abs=1e-5)
    assert np.isnan(t[L.T_GEOMETRIC][0, 0]) and np.isnan(t[L.T_FUSED][0, 0])
    assert np.all(np.isnan(t[L.T_APPEARANCE]))  # no camera: no appearance
    assert np.array_equal(t[L.T_FUSED], t[L.T_GEOMETRIC], equal_nan=True)
    assert api.get("/health").json()["services"]["fuser"]["status"] == "degraded"


def test_map_selectors_over_rest_and_zenoh(api: TestClient, pub: Callable[[str, bytes], None],
                                           client: Callable[[], zenoh.Session]) -> None:
    feed_elevation(api, pub)
    r = api.get("/maps/fused", params={"layers": "t_fused,elevation", "bbox": "-0.5,-0.5,0.5,0.5"})
    sub = decode(r.content, GridMap)
    assert list(sub.layers) == ["t_fused", "elevation"] and sub.shape == (11, 11)
    assert sub.origin == pytest.approx((-0.5, -0.5))
    png = api.get("/maps/fused", params={"format": "png", "layers": "t_fused"})
    assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"
    assert api.get("/maps/fused", params={"layers": "nope"}).status_code == 422
    assert api.get("/maps/fused", params={"bbox": "1,2"}).status_code == 422
    s = client()
    replies = get_bytes(s, keys.map_key("robot", "fused") + "?layers=t_geometric", 3.0)
    assert len(replies) == 1 and list(decode(replies[0][1], GridMap).layers) == ["t_geometric"]
    assert api.get("/maps/elevation").status_code == 200


def test_preview_stream_is_rate_bounded_and_expands_to_the_fused_map(
        settings: FuserSettings, pub: Callable[[str, bytes], None], client: Callable[[], zenoh.Session]) -> None:
    """map/fused/preview at no more than its rate however fast the maps come; each one expands to a
    fused map the fuser published, within the quantisation; a get takes other layers and a bbox."""
    from common.messages import MapPreview
    from common.preview import expand

    settings = settings.model_copy(update={"fuser": settings.fuser.model_copy(
        update={"preview_rate_hz": 2.0, "preview_layers": [L.T_FUSED, L.ELEVATION, L.CLASS_ID]})})
    s = client()
    previews: list[tuple[float, bytes]] = []
    sub = s.declare_subscriber(keys.map_preview("robot", "fused"),
                               lambda x: previews.append((time.monotonic(), x.payload.to_bytes())))
    fused_maps: dict[int, GridMap] = {}
    sub2 = s.declare_subscriber(keys.map_key("robot", "fused"),
                                lambda x: fused_maps.setdefault(decode(x.payload.to_bytes(), GridMap).seq,
                                                                decode(x.payload.to_bytes(), GridMap)))
    with TestClient(build_app(settings)) as api:
        feed_elevation(api, pub)
        t0, seq = time.monotonic(), 100
        while time.monotonic() - t0 < 3.0 or len(previews) < 3:  # maps far faster than 2 Hz
            seq += 1
            pub(keys.map_key("robot", "elevation"), encode(elevation_map(seq)))
            time.sleep(0.02)
            assert time.monotonic() - t0 < 60, "no previews"
        sent = api.get("/health").json()["services"]["fuser"]["counters"]
        gaps = np.diff([t for t, _ in previews])
        # The fuser's own clock spaces them >= 0.5 s; arrival may bunch by the transport's jitter only.
        assert sent["published"] > 4 * sent["published.preview"] and np.median(gaps) >= 0.4, (sent, gaps)
        p = decode(previews[-1][1], MapPreview)
        assert set(p.layers) == {L.T_FUSED, L.ELEVATION, L.CLASS_ID}
        m = wait_for(lambda: fused_maps.get(p.seq), 10.0, what="the fused map the preview was made from")
        assert m.stamp_ns == p.stamp_ns
        back = expand(p)
        ok = np.isfinite(m.layers[L.T_FUSED])
        np.testing.assert_array_equal(np.isfinite(back.layers[L.T_FUSED]), ok)
        assert np.abs(back.layers[L.T_FUSED][ok] - m.layers[L.T_FUSED][ok]).max() <= 1 / 508 + 1e-7
        np.testing.assert_array_equal(back.layers[L.CLASS_ID], m.layers[L.CLASS_ID])
        got = get_bytes(s, keys.map_preview("robot", "fused") + "?layers=t_geometric;bbox=-0.5,-0.5,0.5,0.5", 3.0)
        q = decode(got[0][1], MapPreview)
        assert list(q.layers) == [L.T_GEOMETRIC] and q.shape == (11, 11)
        bad = list(s.get(keys.map_preview("robot", "fused") + "?format=png", timeout=3.0))
        assert bad and bad[0].err is not None
    sub.undeclare()
    sub2.undeclare()


def test_writes_need_the_token(api: TestClient) -> None:
    v = api.get("/config").json()["version"]
    assert api.patch("/config", json={"fusion": {"mode": "min"}}).status_code == 401
    r = api.patch("/config", json={"fusion": {"mode": "min"}}, headers={"Authorization": "Bearer wrong"})
    assert r.status_code == 403
    assert api.get("/config").json()["version"] == v
    assert api.get("/config").json()["body"]["fusion"]["mode"] == "weighted_mean"


@pytest.mark.parametrize(("patch", "field"), [
    ({"fusion": {"w_geometric": 0.9}}, "fusion"),
    ({"traversability": {"weights": {"slope": 0.9}}}, "weights"),
    ({"traversability": {"step_critical_m": -1}}, "step_critical_m"),
    ({"traversability": {"bogus": 1}}, "bogus"),
    ({"fusion": {"w_geometric": "heavy"}}, "w_geometric"),
    ({"class_scores": {"mud": 2}}, "mud"),
])
def test_invalid_patch_is_422_naming_the_field_and_changes_nothing(api: TestClient, patch: dict,
                                                                   field: str) -> None:
    before = api.get("/config").json()
    r = api.patch("/config", json=patch, headers=AUTH)
    assert r.status_code == 422
    assert field in str([e["loc"] for e in r.json()["detail"]])
    assert api.get("/config").json() == before


def test_valid_patch_changes_the_next_map_is_published_and_survives_restart(
        api: TestClient, pub: Callable[[str, bytes], None], settings: FuserSettings,
        client: Callable[[], zenoh.Session]) -> None:
    m0 = feed_elevation(api, pub)
    v0 = api.get("/config").json()["version"]
    r = api.patch("/config", json={"traversability": {"step_critical_m": 0.1}}, headers=AUTH)
    assert r.status_code == 200 and r.json()["version"] == v0 + 1
    def refused() -> GridMap | None:  # the PATCH alone triggers a new fusion, no new input needed
        m = fused(api, m0.seq + 1)
        return m if m is not None and abs(m.layers[L.T_STEP][5, 5] - (1 - 0.05 / 0.1)) < 1e-5 else None

    wait_for(refused, 5.0, what="a map fused with the new config")
    cfg = decode(get_bytes(client(), keys.config("robot"), 3.0)[0][1], Config)
    assert cfg.version == v0 + 1 and cfg.body["traversability"]["step_critical_m"] == 0.1
    api.__exit__(None, None, None)
    with TestClient(build_app(settings)) as again:
        body = again.get("/config").json()
        assert body["version"] == v0 + 1 and body["body"]["traversability"]["step_critical_m"] == 0.1


def test_camera_dropout_falls_back_to_geometry_and_recovers(api: TestClient,
                                                            pub: Callable[[str, bytes], None]) -> None:
    feed_elevation(api, pub)

    def with_camera() -> GridMap | None:
        pub(keys.semantic("robot", "front"), encode(semantic_image()))
        pub(keys.map_key("robot", "elevation"), encode(elevation_map(99)))
        m = fused(api)
        return m if m is not None and np.isfinite(m.layers[L.T_APPEARANCE]).any() else None

    m = wait_for(with_camera, 10.0, 0.1, "appearance on the map")
    seen = np.isfinite(m.layers[L.T_APPEARANCE])
    assert np.all(m.layers[L.T_APPEARANCE][seen] == 1.0)  # asphalt
    assert np.all(m.layers[L.CLASS_ID][seen] == 8)
    # cells ahead of the camera (+x) are seen, cells behind it are not
    ix_front, ix_back = GEOM.index_of(np.array([1.5, 0.0]))[0], GEOM.index_of(np.array([-1.5, 0.0]))[0]
    iy0 = GEOM.index_of(np.array([0.0, 0.0]))[1]
    assert seen[ix_front, iy0] and not seen[ix_back, iy0]
    tg = m.layers[L.T_GEOMETRIC]
    assert np.allclose(m.layers[L.T_FUSED][seen], 0.5 * tg[seen] + 0.5)
    t_drop = time.monotonic()

    def geometry_only() -> GridMap | None:
        pub(keys.map_key("robot", "elevation"), encode(elevation_map(100)))
        m = fused(api)
        return m if m is not None and not np.isfinite(m.layers[L.T_APPEARANCE]).any() else None

    m2 = wait_for(geometry_only, 5.0, 0.05, "geometry-only map after camera loss")
    assert time.monotonic() - t_drop < 0.5 + 1.0  # within stale_after_s plus one publication
    assert np.array_equal(m2.layers[L.T_FUSED], m2.layers[L.T_GEOMETRIC], equal_nan=True)
    assert wait_for(lambda: api.get("/health").json()["services"]["fuser"]["status"] == "degraded", 3.0)
    wait_for(with_camera, 10.0, 0.1, "appearance back after the camera returns")


def test_fleet_health_metrics_and_dashboard(api: TestClient, pub: Callable[[str, bytes], None]) -> None:
    for name in ("mapper", "segmenter"):
        h = Health(stamp_ns=time.time_ns(), frame_id="", service=name, status="ok", sensors={},
                   counters={"received": 3}, config_version=1, detail="")
        def heard(name: str = name, h: Health = h) -> bool:
            pub(keys.health("robot", name), encode(h))
            return bool(api.get("/health").json()["services"][name]["status"] == "ok")

        wait_for(heard, 5.0, 0.1, f"{name} in the fleet health")
    body = api.get("/health").json()
    assert set(body["services"]) == {"segmenter", "mapper", "fuser"}
    metrics = api.get("/metrics").text
    assert 'tta_events_total{service="mapper",event="received"} 3' in metrics
    assert "tta_config_version" in metrics
    page = api.get("/")
    assert page.status_code == 200 and "dashboard.js" in page.text
    assert api.get("/dashboard.js").status_code == 200


def test_bad_messages_are_counted_and_change_nothing(api: TestClient, pub: Callable[[str, bytes], None]) -> None:
    feed_elevation(api, pub)
    m0 = settled(api)
    pub(keys.map_key("robot", "elevation"), b"garbage")
    pub(keys.semantic("robot", "front"), b"\x93\x01\x02")
    wait_for(lambda: api.get("/health").json()["services"]["fuser"]["counters"].get("rejected", 0) >= 2, 5.0)
    m1 = fused(api)
    assert m1 is not None and m1.seq == m0.seq


@pytest.mark.parametrize(("mode", "status"), [("open", 200), ("loopback", 200), ("token", 401)])
def test_read_access_is_configurable(settings: FuserSettings, mode: str, status: int) -> None:
    s = settings.model_copy(update={"fuser": settings.fuser.model_copy(update={"read_access": mode})})
    with TestClient(build_app(s)) as c:  # TestClient counts as a loopback client
        assert c.get("/config").status_code == status
        assert c.get("/config", headers=AUTH).status_code == 200
        wrong = c.get("/config", headers={"Authorization": "Bearer wrong"}).status_code
        assert wrong == (403 if mode == "token" else 200)


def test_a_full_disk_during_patch_is_507_and_changes_nothing(api: TestClient, settings: FuserSettings,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    state = settings.fuser.state_path
    assert state is not None
    assert api.patch("/config", json={"traversability": {"step_critical_m": 0.1}}, headers=AUTH).status_code == 200
    before, on_disk = api.get("/config").json(), state.read_bytes()

    def enospc(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", enospc)
    r = api.patch("/config", json={"fusion": {"mode": "min"}}, headers=AUTH)
    assert r.status_code == 507
    assert "No space left on device" in r.json()["detail"] and "tunables.json" in r.json()["detail"]
    assert api.get("/config").json() == before
    assert state.read_bytes() == on_disk
    monkeypatch.undo()
    r = api.patch("/config", json={"fusion": {"mode": "min"}}, headers=AUTH)
    assert r.status_code == 200 and r.json()["version"] == before["version"] + 1


@pytest.mark.parametrize("content", [b"", b'{"version": 3, "bo'], ids=["empty", "truncated"])
def test_a_fuser_on_a_corrupt_state_file_starts_degraded_on_defaults(settings: FuserSettings,
                                                                     content: bytes) -> None:
    state = settings.fuser.state_path
    assert state is not None
    state.write_bytes(content)
    with TestClient(build_app(settings)) as c:
        body = c.get("/config").json()
        assert body["body"] == Tunables().model_dump(mode="json") and body["version"] == 1
        fuser = c.get("/health").json()["services"]["fuser"]
        assert fuser["status"] == "degraded"
        assert "state file" in fuser["detail"] and str(state) in fuser["detail"]
        assert state.with_name(state.name + ".corrupt").read_bytes() == content
        assert c.patch("/config", json={"fusion": {"mode": "min"}}, headers=AUTH).status_code == 200
        assert "state file" not in c.get("/health").json()["services"]["fuser"]["detail"]


def test_a_20_mb_unauthenticated_patch_is_413_before_its_body_is_read(settings: FuserSettings) -> None:
    """Over a real socket: the headers announce 20 MB, a few bytes follow, and the answer comes at once
    (a server that read the body would wait for the rest); no token is needed to be refused."""
    import socket
    import threading

    import uvicorn

    from tests.conftest import free_port

    port = free_port()
    s = settings.model_copy(update={"http": settings.http.model_copy(update={"port": port})})
    srv = uvicorn.Server(uvicorn.Config(build_app(s), host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    try:
        wait_for(lambda: srv.started, 20.0, what="the API listening")
        with socket.create_connection(("127.0.0.1", port), timeout=10.0) as sock:
            sock.sendall(b"PATCH /config HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                         b"Content-Length: 20971520\r\n\r\n{\"fusion\":")
            head = b""
            while b"larger than" not in head and (part := sock.recv(4096)):
                head += part  # the answer, then the server closes
        assert head.startswith(b"HTTP/1.1 413"), head[:200]
        assert b"larger than" in head
        big = b'{"fusion": {"mode": "' + b"x" * (2 << 20) + b'"}}'
        with socket.create_connection(("127.0.0.1", port), timeout=10.0) as sock:  # chunked: no length announced
            sock.sendall(b"PATCH /config HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                         b"Transfer-Encoding: chunked\r\n\r\n")
            try:
                for i in range(0, len(big), 65536):
                    part = big[i:i + 65536]
                    sock.sendall(f"{len(part):x}\r\n".encode() + part + b"\r\n")
            except OSError:
                pass  # the server may close before the rest is sent
            assert sock.recv(4096).startswith(b"HTTP/1.1 413")
        with httpx.Client() as c:  # a normal-size PATCH still works
            r = c.patch(f"http://127.0.0.1:{port}/config", json={"fusion": {"mode": "min"}}, headers=AUTH)
            assert r.status_code == 200
    finally:
        srv.should_exit = True
        thread.join(timeout=10)
