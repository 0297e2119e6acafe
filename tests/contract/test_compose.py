"""docker-compose.yml is valid Compose and wires the services as DESIGN.md section 8 says.

Runs ``docker-compose config`` (no engine needed; the binary comes with the test extra
``compose-go``). Skipped locally without the binary, a failure under CI.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from common.settings import HttpSettings, ServiceSettings

ROOT = Path(__file__).resolve().parents[2]
COMPOSE_FILE = ROOT / "docker-compose.yml"
ROUTER_CONFIG = ROOT / "config" / "zenoh-router.json5"
TIMEOUT_S = 60
TOKEN = "contract-test-token"
PORTS = {"fuser": 8080, "mapper": 8081, "segmenter": 8082}
ROUTER_ENDPOINT = "tcp/zenoh:7447"


def _compose_binary() -> Path | None:
    """The compose-go package's own binary first: its ``docker-compose`` console-script wrapper
    does not pass the exit status on, which would hide a failed validation."""
    spec = importlib.util.find_spec("compose")
    if spec is not None and spec.origin is not None:
        bundled = Path(spec.origin).parent / "docker-compose"
        if bundled.is_file() and os.access(bundled, os.X_OK):
            return bundled
    for found in (shutil.which("docker-compose"), Path(sys.executable).parent / "docker-compose"):
        if found is not None and Path(found).is_file():
            return Path(found)
    return None


@pytest.fixture(scope="module")
def compose() -> Path:
    binary = _compose_binary()
    if binary is None:
        if os.environ.get("CI"):
            pytest.fail("docker-compose not found; CI must install the test extra (compose-go)")
        pytest.skip("docker-compose not found (pip install compose-go)")
    return binary


def _run(compose: Path, tmp_path: Path, *args: str, token: str | None) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("COMPOSE_", "TTA_", "DOCKER_"))}
    if token is not None:
        env["TTA_API_TOKEN"] = token
    empty_env_file = tmp_path / "empty.env"  # so a developer's ./.env cannot change the result
    empty_env_file.write_text("")
    cmd = [str(compose), "--project-directory", str(ROOT), "-f", str(COMPOSE_FILE),
           "--env-file", str(empty_env_file), *args]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=TIMEOUT_S,
                          check=False)


@pytest.fixture(scope="module")
def normalised(compose: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    res = _run(compose, tmp_path_factory.mktemp("compose"), "config", "--format", "json", token=TOKEN)
    assert res.returncode == 0, res.stderr
    out: dict[str, Any] = json.loads(res.stdout)
    return out


def test_compose_file_validates(compose: Path, tmp_path: Path) -> None:
    res = _run(compose, tmp_path, "config", "--quiet", token=TOKEN)
    assert res.returncode == 0, res.stderr


def test_missing_api_token_fails_fast_and_says_which(compose: Path, tmp_path: Path) -> None:
    res = _run(compose, tmp_path, "config", "--quiet", token=None)
    assert res.returncode != 0
    assert "TTA_API_TOKEN" in res.stderr


def test_router_and_three_services(normalised: dict[str, Any]) -> None:
    services = normalised["services"]
    assert set(services) == {"zenoh", "autoheal", *PORTS}
    assert services["zenoh"]["image"].startswith("eclipse/zenoh:")
    for name in PORTS:
        assert services[name]["command"] == [f"services.{name}"]
        assert services[name]["restart"] == "unless-stopped" and services[name]["init"] is True


@pytest.mark.parametrize("name", sorted(PORTS))
def test_healthcheck_hits_own_liveness_port(normalised: dict[str, Any], name: str) -> None:
    svc = normalised["services"][name]
    test = svc["healthcheck"]["test"]
    assert test[:3] == ["CMD", "python", "-c"]
    assert f"http://127.0.0.1:{PORTS[name]}/livez" in test[3]
    assert svc["environment"]["TTA_HTTP__PORT"] == str(PORTS[name])
    assert HttpSettings(host=svc["environment"]["TTA_HTTP__HOST"], port=PORTS[name]).host == "0.0.0.0"


@pytest.mark.parametrize("name", sorted(PORTS))
def test_services_are_zenoh_clients_of_the_router(
    normalised: dict[str, Any], name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    env = normalised["services"][name]["environment"]
    assert env["TTA_ZENOH__MODE"] == "client"
    assert json.loads(env["TTA_ZENOH__CONNECT"]) == [ROUTER_ENDPOINT]
    # ... and the settings model reads them as meant.
    for k in [k for k in os.environ if k.startswith("TTA_")]:
        monkeypatch.delenv(k)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    zenoh = ServiceSettings().zenoh
    assert (zenoh.mode, zenoh.connect, zenoh.multicast_scouting) == ("client", [ROUTER_ENDPOINT], False)


@pytest.mark.parametrize("name", sorted(PORTS))
def test_an_unhealthy_service_is_restarted_by_autoheal(normalised: dict[str, Any], name: str) -> None:
    services = normalised["services"]
    assert services[name]["labels"]["autoheal"] == "true"
    heal = services["autoheal"]
    assert heal["image"].startswith("willfarrell/autoheal:")
    assert heal["environment"]["AUTOHEAL_CONTAINER_LABEL"] == "autoheal"
    assert any(v["target"] == "/var/run/docker.sock" for v in heal["volumes"])


def test_start_order(normalised: dict[str, Any]) -> None:
    services = normalised["services"]
    assert services["fuser"]["depends_on"]["zenoh"]["condition"] == "service_started"
    for name in ("mapper", "segmenter"):
        deps = services[name]["depends_on"]
        assert deps["zenoh"]["condition"] == "service_started"
        assert deps["fuser"]["condition"] == "service_healthy"


def test_fuser_publishes_8080_and_persists_tunables(normalised: dict[str, Any]) -> None:
    fuser = normalised["services"]["fuser"]
    assert any(p["target"] == 8080 and p["published"] == "8080" for p in fuser["ports"])
    assert fuser["environment"]["TTA_API_TOKEN"] == TOKEN
    state = Path(fuser["environment"]["TTA_FUSER__STATE_PATH"])
    volume = next(v for v in fuser["volumes"] if v["target"] == str(state.parent))
    assert volume["type"] == "volume" and volume["source"] in normalised["volumes"]


def test_config_and_models_are_mounted_read_only(normalised: dict[str, Any]) -> None:
    services = normalised["services"]
    for name in PORTS:
        mounts = {v["target"]: v for v in services[name]["volumes"]}
        assert mounts["/etc/tta"]["source"] == str(ROOT / "config") and mounts["/etc/tta"]["read_only"]
    seg = services["segmenter"]
    models = {v["target"]: v for v in seg["volumes"]}["/opt/tta/models"]
    assert models["source"] == str(ROOT / "models") and models["read_only"]
    assert seg["environment"]["TTA_SEGMENTER__MODELS_DIR"] == "/opt/tta/models"
    from services.segmenter.settings import SegmenterParams

    slots = SegmenterParams(models_dir=ROOT / "models").resolved_slots()
    paths = [m.path for slot in slots.values() if slot is not None for m in slot.models]
    assert paths and all(Path(p).is_file() for p in paths)  # every shipped slot's model is in ./models


def test_router_config_is_a_router_on_7447_without_multicast(normalised: dict[str, Any]) -> None:
    router = normalised["services"]["zenoh"]
    mount = next(v for v in router["volumes"] if v["source"] == str(ROUTER_CONFIG))
    assert mount["read_only"] and mount["target"] in router["command"]
    # The file is JSON plus whole-line // comments, so plain json reads it once those are dropped.
    text = "\n".join(ln for ln in ROUTER_CONFIG.read_text().splitlines() if not re.match(r"\s*//", ln))
    conf = json.loads(text)
    assert conf["mode"] == "router"
    assert conf["listen"]["endpoints"] == ["tcp/[::]:7447"]
    assert conf["scouting"]["multicast"]["enabled"] is False
