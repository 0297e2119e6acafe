"""The fuser's OpenAPI schema, fuzzed with schemathesis against a live server: no server errors, and
every response conforms to the schema (status codes, content types, bodies)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import httpx
import numpy as np
import pytest
import schemathesis
import uvicorn
from hypothesis import HealthCheck, settings

from common import keys
from common import layers as L
from common.kernels.features import compute_features
from common.messages import GridMap, encode
from common.settings import ZenohSettings
from common.transport import MSGPACK, open_session
from services.fuser.main import build_app
from services.fuser.settings import FuserParams, FuserSettings
from tests.conftest import free_port, wait_for

TOKEN = "fuzz-token"
SCHEMA = schemathesis.openapi.from_dict(
    build_app(FuserSettings(api_token=TOKEN, http={"port": 0})).openapi())


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(ZenohSettings(mode="router", listen=[endpoint], connect=[]))
    port = free_port()
    settings = FuserSettings(zenoh=ZenohSettings(mode="client", connect=[endpoint]), api_token=TOKEN,
                             http={"port": port},
                             fuser=FuserParams(state_path=tmp_path_factory.mktemp("fuzz") / "t.json"))
    srv = uvicorn.Server(uvicorn.Config(build_app(settings), host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    wait_for(lambda: _up(url), 20.0, 0.1, "the fuser API")
    feeder = open_session(ZenohSettings(mode="client", connect=[endpoint]))
    elev = np.zeros((40, 40), np.float32)
    m = GridMap(stamp_ns=time.time_ns(), frame_id="odom", resolution=0.1, origin=(-2.0, -2.0), shape=(40, 40),
                robot_xy=(0.0, 0.0), seq=1, layers={L.ELEVATION: elev, **compute_features(elev, 0.1)})
    wait_for(lambda: (feeder.put(keys.map_key("robot", "elevation"), encode(m), encoding=MSGPACK),
                      httpx.get(url + "/maps/fused").status_code == 200)[1], 10.0, 0.2, "a fused map")
    yield url
    srv.should_exit = True
    thread.join(timeout=10)
    feeder.close()
    router.close()


def _up(url: str) -> bool:
    try:
        return httpx.get(url + "/config", timeout=1.0).status_code == 200
    except httpx.HTTPError:
        return False


@SCHEMA.parametrize()
@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
def test_api_conforms_to_its_schema(case: schemathesis.Case, server: str) -> None:
    # Two endpoints check rules JSON Schema cannot state, so a schema-valid request may rightly get a 4xx:
    # PATCH /config (weights summing to 1, sparse < dense) and GET /maps/{name} (bbox min <= max and
    # overlapping the map, layers present in that map). Every other check applies everywhere.
    # GET /health answers 503 (documented) while a service is down, as here where no peer runs.
    semantic = case.method == "PATCH" or case.path == "/maps/{name}"
    excluded = [schemathesis.checks.positive_data_acceptance] if semantic else []
    if case.path == "/health":
        excluded.append(schemathesis.checks.not_a_server_error)
    case.call_and_validate(base_url=server, headers={"Authorization": f"Bearer {TOKEN}"}, excluded_checks=excluded)


def test_schema_documents_every_endpoint() -> None:
    paths = set(SCHEMA.raw_schema["paths"])
    assert {"/health", "/config", "/maps/{name}", "/maps/{name}/meta", "/metrics"} <= paths


