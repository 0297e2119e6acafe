"""Faults from outside, on the whole system (``tta up --no-sim``): a frozen (SIGSTOP) service is reported down
and restarted, a killed one (SIGKILL) is restarted with the tunables intact; and the watchdog inside a
service that is alive but whose worker is stuck."""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest
import zenoh
from fastapi.testclient import TestClient

from services.mapper.main import build_app
from services.mapper.settings import MapperSettings
from tests.conftest import wait_for, zenoh_settings
from tests.integration.test_system import Running, get_json, start, stop
from tta.supervisor import answers_alive

log = logging.getLogger(__name__)
WATCHDOG_S = 2.0
ENV = {"TTA_WATCHDOG_S": str(WATCHDOG_S), "TTA_FUSER__SERVICE_TIMEOUT_S": str(WATCHDOG_S)}


@pytest.fixture
def system(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Running]:
    for k, v in ENV.items():
        monkeypatch.setenv(k, v)
    r = start(tmp_path, "--no-sim")
    yield r
    for pid in r.children().values():  # a test that failed half-way may leave a child stopped
        try:
            os.kill(pid, signal.SIGCONT)
        except ProcessLookupError:
            pass
    if r.proc.poll() is None:
        stop(r)


def fleet(api: str) -> dict[str, str]:
    try:
        body = httpx.get(api + "/health", timeout=2.0).json()
    except (httpx.HTTPError, ValueError):
        return {}
    return {name: s["status"] for name, s in body.get("services", {}).items()}


def watched(r: Running) -> bool:
    """The supervisor has seen each service's current process alive (it restarts only those)."""
    log = (Path(r.log)).read_text()
    return all(f"{name} (pid {pid}) is alive" in log for name, pid in r.children().items()
               if name in ("fuser", "mapper", "segmenter"))


def all_up(api: str) -> bool:
    """Every service up in the fleet view, and answering its own /livez (which the supervisor watches)."""
    f = fleet(api)
    base, port = api.rsplit(":", 1)
    return len(f) == 3 and "down" not in f.values() and all(
        answers_alive(f"{base}:{int(port) + k}/livez") for k in range(3))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mapper", "segmenter"])
def test_a_frozen_service_is_reported_down_and_restarted(system: Running, name: str) -> None:
    wait_for(lambda: all_up(system.api) and watched(system), 60.0, 0.5, "every service up and watched")
    old = system.children()[name]
    os.kill(old, signal.SIGSTOP)
    t0 = time.monotonic()
    wait_for(lambda: fleet(system.api).get(name) == "down", 30.0, 0.1, f"{name} reported down")
    reported_s = time.monotonic() - t0
    log.info("%s frozen: reported down after %.2f s (watchdog_s %.1f)", name, reported_s, WATCHDOG_S)
    # Bound of the design: silent for service_timeout_s (= watchdog_s here); the slack is for a loaded machine.
    assert reported_s < WATCHDOG_S + 1.0 + 5.0, reported_s
    wait_for(lambda: system.children().get(name) not in (None, old), 60.0, 0.2, f"a new {name} process")
    wait_for(lambda: all_up(system.api), 60.0, 0.5, f"{name} up again")


@pytest.mark.slow
def test_a_frozen_fuser_is_restarted_and_its_api_comes_back(system: Running) -> None:
    wait_for(lambda: all_up(system.api) and watched(system), 60.0, 0.5, "every service up and watched")
    old = system.children()["fuser"]
    os.kill(old, signal.SIGSTOP)
    # Nobody else can report the fuser (it serves the fleet view): the supervisor reports it, then restarts it.
    wait_for(lambda: f"fuser (pid {old}) has not been alive" in system.log.read_text(), 30.0, 0.2,
             "the supervisor reporting the frozen fuser")
    wait_for(lambda: system.children().get("fuser") not in (None, old), 60.0, 0.2, "a new fuser process")
    wait_for(lambda: all_up(system.api) and watched(system), 60.0, 0.5, "the fleet up again")


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fuser", "mapper", "segmenter"])
def test_a_killed_service_is_restarted_with_the_tunables_intact(system: Running, name: str) -> None:
    wait_for(lambda: all_up(system.api) and watched(system), 60.0, 0.5, "every service up and watched")
    auth = {"Authorization": "Bearer system-test"}
    r = httpx.patch(system.api + "/config", json={"fusion": {"mode": "min"}}, headers=auth, timeout=5.0)
    assert r.status_code == 200
    version = r.json()["version"]
    old = system.children()[name]
    os.kill(old, signal.SIGKILL)
    wait_for(lambda: system.children().get(name) not in (None, old), 60.0, 0.2, f"a new {name} process")
    wait_for(lambda: all_up(system.api) and watched(system), 60.0, 0.5, "the fleet up again")
    cfg = get_json(system.api + "/config")
    assert cfg is not None and cfg["version"] == version and cfg["body"]["fusion"]["mode"] == "min"

    def segmenter_has_it() -> bool:
        body = httpx.get(system.api + "/health", timeout=2.0).json()
        return bool(body["services"]["segmenter"].get("config_version") == version)

    wait_for(segmenter_has_it, 30.0, 0.5, "the segmenter on the current config version")


def test_a_stuck_worker_makes_the_service_report_down(client: Callable[[], zenoh.Session], router_endpoint: str,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """The process is alive but its worker loop is stuck: health says down, /health and /livez answer 503."""
    settings = MapperSettings(zenoh=zenoh_settings(router_endpoint), watchdog_s=0.5, health_period_s=0.1)
    release = threading.Event()
    with TestClient(build_app(settings)) as api:
        service = api.app.state.service  # type: ignore[attr-defined]
        assert api.get("/livez").status_code == 200
        monkeypatch.setattr(service, "step", lambda: release.wait(30.0))
        service.wake.set()
        wait_for(lambda: api.get("/livez").status_code == 503, 10.0, 0.05, "livez 503 while stuck")
        h = api.get("/health")
        assert h.status_code == 503 and h.json()["status"] == "down" and "stalled" in h.json()["detail"]
        release.set()
        wait_for(lambda: api.get("/livez").status_code == 200, 10.0, 0.05, "alive again once the step returns")


@pytest.mark.slow
def test_a_router_restart_is_survived(system: Running) -> None:
    """The router dies and comes back (restarted by the supervisor): every service reconnects by itself,
    health flows again, a cloud from an outside client is mapped, and a config change made while the
    router was gone reaches the segmenter (the fuser publishes the config again every few seconds)."""
    from common.settings import ZenohSettings
    from common.transport import open_session
    from tests.integration.test_system import elevation_at

    wait_for(lambda: all_up(system.api) and watched(system), 60.0, 0.5, "every service up and watched")
    old = system.children()["cli"]
    os.kill(old, signal.SIGKILL)
    # A change made while the router is gone (it comes back after a backoff): published into nothing.
    auth = {"Authorization": "Bearer system-test"}
    r = httpx.patch(system.api + "/config", json={"fusion": {"mode": "max"}}, headers=auth, timeout=5.0)
    assert r.status_code == 200
    version = r.json()["version"]
    wait_for(lambda: system.children().get("cli") not in (None, old), 30.0, 0.2, "a new router process")
    wait_for(lambda: all_up(system.api), 60.0, 0.5, "health flowing through the new router")
    with open_session(ZenohSettings(mode="client", connect=[system.router])) as s:
        z = wait_for(lambda: elevation_at(s, 0.61), 30.0, 0.5, "an outside cloud on the map after the restart")
        assert z == pytest.approx(0.61, abs=1e-3)

    def segmenter_version() -> bool:
        body = httpx.get(system.api + "/health", timeout=2.0).json()
        return bool(body["services"]["segmenter"].get("config_version") == version)

    wait_for(segmenter_version, 30.0, 0.5, "the segmenter on the config changed after the restart")
