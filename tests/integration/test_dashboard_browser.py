"""The dashboard in a real headless browser (Debian's chromium through selenium): it loads without
console errors, shows a non-blank map, changes weights through its form, and shows a camera dropout."""

from __future__ import annotations

import os
import shutil
import threading
import time
from collections.abc import Iterator

import httpx
import numpy as np
import pytest
import uvicorn

from common import keys
from common import layers as L
from common.kernels.features import compute_features
from common.messages import GridMap, Health, encode
from common.settings import ZenohSettings
from common.transport import MSGPACK, open_session
from services.fuser.main import build_app
from services.fuser.settings import FuserParams, FuserSettings
from tests.conftest import free_port, wait_for
from tests.integration.test_fuser_api import semantic_image

TOKEN = "browser-token"
CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")
if not (CHROMIUM and DRIVER):
    if os.environ.get("CI"):
        raise RuntimeError("CI needs chromium and chromium-driver (.ci/run installs them)")
    pytest.skip("chromium / chromedriver not installed", allow_module_level=True)

webdriver = pytest.importorskip("selenium.webdriver")
from selenium.webdriver.common.by import By  # noqa: E402


class Feeder:
    """Publishes elevation maps, fleet health and (while ``camera`` is set) a camera's classes."""

    def __init__(self, endpoint: str) -> None:
        self.session = open_session(ZenohSettings(mode="client", connect=[endpoint]))
        self.camera = threading.Event()
        self.camera.set()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)

    def run(self) -> None:
        x = np.linspace(-1, 1, 80)
        elev = (0.3 * np.outer(x, x)).astype(np.float32)  # a saddle: slopes vary across the map
        seq = 0
        while not self.stop.is_set():
            seq += 1
            m = GridMap(stamp_ns=time.time_ns(), frame_id="odom", resolution=0.05, origin=(-2.0, -2.0),
                        shape=(80, 80), robot_xy=(0.5, 0.2), seq=seq,
                        layers={L.ELEVATION: elev, **compute_features(elev, 0.05)})
            self.session.put(keys.map_key("robot", "elevation"), encode(m), encoding=MSGPACK)
            for name in ("mapper", "segmenter"):
                h = Health(stamp_ns=time.time_ns(), frame_id="", service=name, status="ok", sensors={},
                           counters={}, config_version=1, detail="",
                           info={"tier": "sparse", "density": 0.1, "latency_ms": 9.5} if name == "segmenter" else {})
                self.session.put(keys.health("robot", name), encode(h), encoding=MSGPACK)
            if self.camera.is_set():
                self.session.put(keys.semantic("robot", "front"), encode(semantic_image()), encoding=MSGPACK)
            self.stop.wait(0.1)


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Feeder]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(ZenohSettings(mode="router", listen=[endpoint], connect=[]))
    port = free_port()
    settings = FuserSettings(zenoh=ZenohSettings(mode="client", connect=[endpoint]), api_token=TOKEN,
                             http={"port": port}, stale_after_s=0.5,
                             fuser=FuserParams(state_path=tmp_path_factory.mktemp("dash") / "t.json"))
    srv = uvicorn.Server(uvicorn.Config(build_app(settings), host="127.0.0.1", port=port, log_level="warning"))
    threading.Thread(target=srv.run, daemon=True).start()
    url = f"http://127.0.0.1:{port}"
    feeder = Feeder(endpoint)
    feeder.thread.start()
    wait_for(lambda: _ok(url + "/maps/fused"), 20.0, 0.2, "a fused map")
    yield url, feeder
    feeder.stop.set()
    feeder.thread.join(5)
    srv.should_exit = True
    feeder.session.close()
    router.close()


def _ok(url: str) -> bool:
    try:
        return httpx.get(url, timeout=1.0).status_code == 200
    except httpx.HTTPError:
        return False


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1280,900"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    drv = webdriver.Chrome(options=opts, service=webdriver.ChromeService(executable_path=DRIVER))
    yield drv
    drv.quit()


MAP_PIXELS = """
const img = document.getElementById('map');
if (!img.complete || img.naturalWidth === 0) return -1;
const c = document.createElement('canvas'); c.width = img.naturalWidth; c.height = img.naturalHeight;
const g = c.getContext('2d'); g.drawImage(img, 0, 0);
const d = g.getImageData(0, 0, c.width, c.height).data;
let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++;
return n;
"""


def test_dashboard_shows_the_map_health_and_tunes_weights(site: tuple[str, Feeder], browser: object) -> None:
    url, feeder = site
    drv = browser
    drv.get(url + "/")  # type: ignore[attr-defined]
    wait_for(lambda: drv.execute_script(MAP_PIXELS) > 1000, 10.0, 0.2, "a non-blank map image")  # type: ignore
    wait_for(lambda: drv.find_element(By.ID, "overall").text == "ok", 10.0, 0.2, "overall ok")  # type: ignore
    assert drv.find_element(By.ID, "tier").text == "sparse"  # type: ignore[attr-defined]
    assert drv.find_element(By.ID, "robot").is_displayed()  # type: ignore[attr-defined]
    version = httpx.get(url + "/config").json()["version"]

    def submit(w_g: str, w_a: str) -> None:
        for name, value in (("fusion.w_geometric", w_g), ("fusion.w_appearance", w_a), ("token", TOKEN)):
            el = drv.find_element(By.NAME, name)  # type: ignore[attr-defined]
            el.clear()
            el.send_keys(value)
        drv.find_element(By.CSS_SELECTOR, "#tune button").click()  # type: ignore[attr-defined]

    submit("0.9", "0.3")  # refused: the weights do not sum to 1
    wait_for(lambda: "422" in drv.find_element(By.ID, "form-error").text, 5.0, 0.1, "the refusal")  # type: ignore
    assert "fusion" in drv.find_element(By.ID, "form-error").text  # type: ignore[attr-defined]
    assert httpx.get(url + "/config").json()["version"] == version
    submit("0.6", "0.4")
    wait_for(lambda: f"version {version + 1}" in drv.find_element(By.ID, "form-ok").text, 5.0, 0.1)  # type: ignore
    assert httpx.get(url + "/config").json()["body"]["fusion"]["w_geometric"] == 0.6

    feeder.camera.clear()  # the camera drops out
    wait_for(lambda: drv.find_element(By.ID, "overall").text == "degraded", 10.0, 0.2, "degraded shown")  # type: ignore
    assert "degraded" in drv.find_element(By.ID, "health").text  # type: ignore[attr-defined]
    feeder.camera.set()
    wait_for(lambda: drv.find_element(By.ID, "overall").text == "ok", 10.0, 0.2, "ok again")  # type: ignore
    severe = [e for e in drv.get_log("browser") if e["level"] == "SEVERE"]  # type: ignore[attr-defined]
    refused = [e for e in severe if e["source"] == "network" and "/config" in e["message"] and "422" in e["message"]]
    assert len(refused) == 1  # the deliberate refusal above; nothing else failed or threw
    assert [e for e in severe if e not in refused] == []
