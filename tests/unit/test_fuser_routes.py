"""The fuser's REST pieces one by one, without Zenoh: dependencies, route functions, error handlers, the fleet."""

from __future__ import annotations

import json
import time
from types import SimpleNamespace
from typing import Any, cast

import numpy as np
import pytest
from fastapi import FastAPI, HTTPException
from fastapi.security import HTTPAuthorizationCredentials
from fastapi.testclient import TestClient
from pydantic import ValidationError
from starlette.requests import Request

from common import keys
from common import layers as L
from common.errors import ConfigError, InvalidInput
from common.messages import GridMap, Health, encode
from common.settings import Tunables, apply_patch
from common.transport import Received
from services.fuser.api import config_error, install_error_handlers, settings_validation_error
from services.fuser.config_store import ConfigStore
from services.fuser.deps import get_fuser, is_loopback, require_read, require_token
from services.fuser.main import build_app
from services.fuser.routes.config import get_config, patch_config
from services.fuser.routes.health import fleet_health, worst
from services.fuser.routes.maps import get_map, map_meta
from services.fuser.routes.metrics import MEDIA_TYPE, metrics, prometheus_text
from services.fuser.schemas import ServiceHealth, TunablesPatch
from services.fuser.service import Fuser, Peer
from services.fuser.settings import FuserSettings
from services.mapserve import LatestMap
from services.runtime import SensorState, get_health, ready

TOKEN = "s3cret"


class StubFuser:
    """What the routes use of a Fuser: the config store, the two maps and the fleet."""

    def __init__(self, fleet: dict[str, ServiceHealth] | None = None) -> None:
        self.store = ConfigStore(None)
        self.elevation = LatestMap()
        self.fused = LatestMap()
        self.updates: list[dict[str, Any]] = []
        self._fleet = fleet or {}

    def fleet(self) -> dict[str, ServiceHealth]:
        return self._fleet

    def patch_config(self, update: dict[str, Any]) -> tuple[Tunables, int]:
        self.updates.append(update)
        return self.store.patch(update)


def as_fuser(stub: StubFuser) -> Fuser:
    return cast(Fuser, stub)


def request(write_token: str | None = TOKEN, read_access: str = "open", client: str = "127.0.0.1",
            headers: dict[str, str] | None = None, query: bytes = b"", service: object = None) -> Request:
    state = SimpleNamespace(write_token=write_token, read_access=read_access, service=service)
    return Request({"type": "http", "method": "GET", "path": "/", "query_string": query,
                    "headers": [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()],
                    "client": (client, 50000), "app": SimpleNamespace(state=state)})


def bearer(token: str) -> HTTPAuthorizationCredentials:
    return HTTPAuthorizationCredentials(scheme="Bearer", credentials=token)


def grid_map(seq: int = 7) -> GridMap:
    return GridMap(stamp_ns=123, frame_id="odom", resolution=0.1, origin=(-1.0, -1.0), shape=(20, 20),
                   robot_xy=(0.5, 0.25), seq=seq,
                   layers={L.ELEVATION: np.zeros((20, 20), np.float32), L.T_FUSED: np.ones((20, 20), np.float32)})


def health(service: str, sensors: dict[str, dict[str, Any]] | None = None, info: dict[str, Any] | None = None,
           status: str = "ok") -> Health:
    return Health(stamp_ns=time.time_ns(), frame_id="", service=service, status=status,  # type: ignore[arg-type]
                  sensors=sensors or {}, counters={"received": 3}, config_version=2, detail="", info=info)


# --- dependencies -----------------------------------------------------------------------------------------------

def test_require_token_without_credentials_is_401_asking_for_bearer() -> None:
    with pytest.raises(HTTPException) as e:
        require_token(request(), None)
    assert e.value.status_code == 401 and e.value.headers == {"WWW-Authenticate": "Bearer"}


def test_require_token_with_a_wrong_token_is_403() -> None:
    with pytest.raises(HTTPException) as e:
        require_token(request(), bearer("wrong"))
    assert e.value.status_code == 403 and e.value.detail == "invalid token"


def test_require_token_refuses_every_write_when_no_token_is_configured() -> None:
    with pytest.raises(HTTPException) as e:
        require_token(request(write_token=None), bearer(TOKEN))
    assert e.value.status_code == 403 and "writes are disabled" in e.value.detail


def test_require_token_accepts_the_configured_token() -> None:
    require_token(request(), bearer(TOKEN))  # raises nothing


@pytest.mark.parametrize(("mode", "client", "headers", "status"), [
    ("open", "203.0.113.9", {}, None),
    ("loopback", "127.0.0.1", {}, None),
    ("loopback", "203.0.113.9", {}, 401),
    ("loopback", "203.0.113.9", {"Authorization": f"Bearer {TOKEN}"}, None),
    ("token", "127.0.0.1", {}, 401),
    ("token", "127.0.0.1", {"Authorization": f"Basic {TOKEN}"}, 401),  # not a bearer token: as if none
    ("token", "127.0.0.1", {"Authorization": "Bearer wrong"}, 403),
    ("token", "127.0.0.1", {"Authorization": f"bearer {TOKEN}"}, None),  # the scheme is case-insensitive
])
def test_require_read_follows_read_access(mode: str, client: str, headers: dict[str, str],
                                          status: int | None) -> None:
    r = request(read_access=mode, client=client, headers=headers)
    if status is None:
        require_read(r)  # raises nothing
    else:
        with pytest.raises(HTTPException) as e:
            require_read(r)
        assert e.value.status_code == status


@pytest.mark.parametrize(("host", "expected"), [
    ("127.0.0.1", True), ("127.8.9.10", True), ("::1", True), ("localhost", True), ("testclient", True),
    ("10.0.0.1", False), ("::ffff:10.0.0.1", False), ("example.com", False), ("", False),
])
def test_is_loopback(host: str, expected: bool) -> None:
    assert is_loopback(host) is expected


def test_get_fuser_is_503_until_the_service_runs() -> None:
    with pytest.raises(HTTPException) as e:
        get_fuser(request(service=None))
    assert e.value.status_code == 503
    stub = StubFuser()
    assert get_fuser(request(service=stub)) is as_fuser(stub)


# --- health and metrics -----------------------------------------------------------------------------------------

@pytest.mark.parametrize(("statuses", "expected"), [
    ([], "ok"), (["ok", "ok"], "ok"), (["ok", "degraded"], "degraded"), (["degraded", "down", "ok"], "down"),
])
def test_worst(statuses: list[Any], expected: str) -> None:
    assert worst(statuses) == expected
    assert worst(iter(statuses)) == expected  # any iterable, consumed once


FLEET = {
    "segmenter": ServiceHealth(service="segmenter", status="down", detail="never heard from"),
    "mapper": ServiceHealth(service="mapper", status="ok", counters={"rejected": 1, "received": 3}, age_s=0.1,
                            sensors={"lidar": SensorState(age_s=0.1, state="ok")}),
    "fuser": ServiceHealth(service="fuser", status="degraded", counters={}, age_s=0.0),
}


def test_prometheus_text_lists_liveness_and_sorted_counters_per_service() -> None:
    assert prometheus_text(FLEET, 4) == (
        "# TYPE tta_up gauge\n# TYPE tta_events_total counter\n# TYPE tta_config_version gauge\n"
        'tta_up{service="segmenter"} 0\n'
        'tta_up{service="mapper"} 1\n'
        'tta_events_total{service="mapper",event="received"} 3\n'
        'tta_events_total{service="mapper",event="rejected"} 1\n'
        'tta_up{service="fuser"} 1\n'
        "tta_config_version 4\n")


def test_metrics_route_serves_prometheus_text() -> None:
    r = metrics(as_fuser(StubFuser(FLEET)))
    assert r.media_type == MEDIA_TYPE == "text/plain; version=0.0.4"
    assert bytes(r.body).decode().endswith("tta_config_version 1\n")


def test_fleet_health_is_the_worst_of_the_services_and_503_when_one_is_down() -> None:
    response = SimpleNamespace(status_code=200)
    body = fleet_health(as_fuser(StubFuser(FLEET)), response)  # type: ignore[arg-type]
    assert body.status == "down" and set(body.services) == {"segmenter", "mapper", "fuser"}
    assert response.status_code == 503
    ok_only = {k: v for k, v in FLEET.items() if k == "mapper"}
    response = SimpleNamespace(status_code=200)
    assert fleet_health(as_fuser(StubFuser(ok_only)), response).status == "ok"  # type: ignore[arg-type]
    assert response.status_code == 200


def test_never_heard_from_keeps_its_keys_and_adds_only_empty_defaults() -> None:
    entry = json.loads(FLEET["segmenter"].model_dump_json())
    assert entry == {"service": "segmenter", "status": "down", "detail": "never heard from", "sensors": {},
                     "counters": {}, "config_version": 0, "info": None, "age_s": None}
    assert list(entry)[:2] == ["service", "status"]


def test_process_health_is_503_when_down_and_ready_once_started() -> None:
    service = SimpleNamespace(health=lambda: health("mapper", status="down"))
    response = SimpleNamespace(status_code=200)
    h = get_health(request(service=service), response)  # type: ignore[arg-type]
    assert h.status == "down" and response.status_code == 503
    assert ready(request(service=service)).ready is True
    assert ready(request(service=None)).ready is False


# --- the fleet (Fuser.fleet on a stand-in: it needs no Zenoh) ---------------------------------------------------

def fleet_of(peers: dict[str, tuple[Health, float]], timeout_s: float = 3.0) -> dict[str, ServiceHealth]:
    now = time.monotonic()
    me = SimpleNamespace(name="fuser", health=lambda: health("fuser"),
                         peers={n: Peer(h, now - age) for n, (h, age) in peers.items()},
                         fs=SimpleNamespace(fuser=SimpleNamespace(service_timeout_s=timeout_s)))
    return Fuser.fleet(cast(Fuser, me))


def test_fleet_reports_a_peer_with_invalid_sensors_as_down_and_keeps_the_others() -> None:
    out = fleet_of({"mapper": (health("mapper", sensors={"lidar": {"age_s": 0.1, "state": "late"}}), 0.2),
                    "segmenter": (health("segmenter", sensors={"front": {"age_s": 0.1, "state": "ok"}}), 0.2)})
    assert out["mapper"].status == "down"
    assert out["mapper"].detail.startswith("health is invalid: sensors.lidar.state")
    assert out["mapper"].age_s == pytest.approx(0.2, abs=0.05)
    assert out["segmenter"].status == "ok" and out["segmenter"].sensors["front"].state == "ok"
    assert out["fuser"].status == "ok" and out["fuser"].age_s == 0.0


def test_fleet_accepts_the_mappers_sources_table_in_info() -> None:
    out = fleet_of({"mapper": (health("mapper", info={"integrate_ms": 1.5, "sources": {"lidar/top": 0}}), 0.1)})
    assert out["mapper"].status == "ok" and out["mapper"].info == {"integrate_ms": 1.5, "sources": {"lidar/top": 0}}
    assert out["segmenter"].status == "down" and out["segmenter"].detail == "never heard from"


def test_fleet_reports_a_silent_peer_as_down_even_if_its_health_is_invalid() -> None:
    out = fleet_of({"mapper": (health("mapper", sensors={"lidar": {"state": "ok"}}), 5.0),
                    "segmenter": (health("segmenter"), 5.0)}, timeout_s=3.0)
    assert out["mapper"].status == "down" and out["mapper"].detail.startswith("silent for 5.0")
    assert out["segmenter"].status == "down" and out["segmenter"].counters == {"received": 3}


def test_health_of_an_optional_service_is_kept_and_a_stranger_or_a_wrong_key_is_spoofed() -> None:
    me = SimpleNamespace(name="fuser", robot="robot", peers={})
    Fuser._on_health(cast(Fuser, me), Received(keys.health("robot", "ros2"), encode(health("ros2")), 1.0))
    assert me.peers["ros2"].health.service == "ros2"
    for key, service in ((keys.health("robot", "ros2"), "stranger"), (keys.health("robot", "mapper"), "ros2")):
        with pytest.raises(InvalidInput) as e:
            Fuser._on_health(cast(Fuser, me), Received(key, encode(health(service)), 1.0))
        assert e.value.kind == "spoofed"


def test_fleet_lists_an_optional_service_only_once_heard_from() -> None:
    assert "ros2" not in fleet_of({"mapper": (health("mapper"), 0.1)})
    out = fleet_of({"ros2": (health("ros2"), 0.1)})
    assert out["ros2"].status == "ok" and out["mapper"].detail == "never heard from"
    assert fleet_of({"ros2": (health("ros2"), 5.0)}, timeout_s=3.0)["ros2"].status == "down"


# --- config -----------------------------------------------------------------------------------------------------

def test_patch_config_sends_only_the_fields_that_were_set() -> None:
    stub = StubFuser()
    out = patch_config(TunablesPatch.model_validate({"fusion": {"mode": "min"}}), as_fuser(stub))
    assert stub.updates == [{"fusion": {"mode": "min"}}]
    assert out.version == 2 and out.body.fusion.mode == "min"
    assert get_config(as_fuser(stub)) == out


@pytest.mark.parametrize("patch", [{"fusion": None}, {"nope": 1}, {"fusion": {"w_geometric": "heavy"}}])
def test_tunables_patch_refuses_nulls_unknown_keys_and_wrong_types(patch: dict[str, Any]) -> None:
    with pytest.raises(ValidationError):
        TunablesPatch.model_validate(patch)


def tree_error() -> ValidationError:
    try:
        apply_patch(Tunables(), {"fusion": {"w_geometric": 0.9}})
    except ValidationError as e:
        return e
    raise AssertionError("w_geometric + w_appearance = 1.4 validated")


def test_settings_validation_error_is_422_in_fastapis_shape_under_body() -> None:
    r = settings_validation_error(request(), tree_error())
    assert r.status_code == 422 and r.media_type == "application/json"
    # byte for byte what the handler inside the route returned before (via HTTPException)
    assert bytes(r.body) == (b'{"detail":[{"loc":["body","fusion"],"msg":"Value error, w_geometric + '
                             b'w_appearance must sum to 1 (got 1.4)","type":"value_error"}]}')


def test_config_error_is_422_with_its_message() -> None:
    r = config_error(request(), ConfigError("config file x.toml: bad"))
    assert r.status_code == 422 and json.loads(bytes(r.body)) == {"detail": "config file x.toml: bad"}


def test_the_app_turns_a_tree_that_does_not_validate_into_422_and_changes_nothing() -> None:
    app = build_app(FuserSettings(api_token=TOKEN, http={"port": 0}))
    stub = StubFuser()
    app.state.service = stub  # no lifespan: no Zenoh
    c = TestClient(app)
    auth = {"Authorization": f"Bearer {TOKEN}"}
    r = c.patch("/config", json={"traversability": {"weights": {"slope": 0.9}}}, headers=auth)
    assert r.status_code == 422
    assert [e["loc"] for e in r.json()["detail"]] == [["body", "traversability", "weights"]]
    assert c.get("/config").json()["version"] == 1
    assert c.patch("/config", json={"fusion": {"mode": "min"}}, headers=auth).json()["version"] == 2


def test_install_error_handlers_registers_both() -> None:
    app = FastAPI()
    install_error_handlers(app)
    assert app.exception_handlers[ValidationError] is settings_validation_error
    assert app.exception_handlers[ConfigError] is config_error


# --- maps -------------------------------------------------------------------------------------------------------

def test_map_meta_is_the_header_of_the_latest_map() -> None:
    stub = StubFuser()
    with pytest.raises(HTTPException) as e:
        map_meta("fused", as_fuser(stub))
    assert e.value.status_code == 404
    stub.fused.set(grid_map(seq=9))
    meta = map_meta("fused", as_fuser(stub))
    assert json.loads(meta.model_dump_json()) == {
        "stamp_ns": 123, "frame_id": "odom", "resolution": 0.1, "origin": [-1.0, -1.0], "shape": [20, 20],
        "robot_xy": [0.5, 0.25], "seq": 9, "layers": sorted([L.ELEVATION, L.T_FUSED])}


def test_get_map_refuses_unknown_query_parameters_and_is_not_cached() -> None:
    stub = StubFuser()
    stub.elevation.set(grid_map())
    with pytest.raises(HTTPException) as e:
        get_map("elevation", as_fuser(stub), request(query=b"layer=elevation"))
    assert e.value.status_code == 422 and "['layer']" in e.value.detail
    with pytest.raises(HTTPException) as e:
        get_map("fused", as_fuser(stub), request())
    assert e.value.status_code == 404
    r = get_map("elevation", as_fuser(stub), request(query=b"format=png"), format="png")
    assert r.media_type == "image/png" and r.headers["cache-control"] == "no-store"


def test_a_405_lists_every_method_of_the_path_also_through_included_routers() -> None:
    from fastapi import FastAPI
    from fastapi.testclient import TestClient

    from services.fuser.api import api_router
    from services.runtime import _allow_header

    app = FastAPI()
    app.middleware("http")(_allow_header)
    app.include_router(api_router)
    app.state.read_access = "open"
    r = TestClient(app).delete("/config")
    assert r.status_code == 405 and r.headers["allow"] == "GET, PATCH"
