"""The Foxglove bridge's parts without a server: settings, the tunables <-> parameter names, the fuser's
refusal messages, the counters' topic kinds, and ``tta up --foxglove``."""

from __future__ import annotations

import httpx
import pytest
from pydantic import ValidationError

pytest.importorskip("foxglove", reason="pip install 'tta[foxglove]'")

from common.settings import Tunables  # noqa: E402
from services.foxglove.params import Refused, TunableParameters, flatten, fuser_message, unflatten  # noqa: E402
from services.foxglove.service import Bucket, topic_kind  # noqa: E402
from services.foxglove.settings import DISPLAY_LAYERS, FoxgloveParams, FoxgloveSettings  # noqa: E402
from services.runtime import Counters  # noqa: E402
from tta.cli import build_children, parser  # noqa: E402


def test_settings_defaults_env_and_checks(monkeypatch: pytest.MonkeyPatch) -> None:
    s = FoxgloveSettings()
    assert (s.foxglove.host, s.foxglove.port, s.http.port) == ("127.0.0.1", 8765, 8084)
    assert not s.foxglove.writable() and s.foxglove.layers == DISPLAY_LAYERS
    monkeypatch.setenv("TTA_FOXGLOVE__LAYERS", "null")
    assert FoxgloveSettings().foxglove.layers is None  # every layer
    monkeypatch.setenv("TTA_FOXGLOVE__PORT", "9999")
    monkeypatch.setenv("TTA_FOXGLOVE__LAYERS", '["t_fused", "elevation"]')
    monkeypatch.setenv("TTA_FOXGLOVE__REST_TOKEN", "secret")
    s = FoxgloveSettings()
    assert s.foxglove.port == 9999 and s.foxglove.layers == ("t_fused", "elevation") and s.foxglove.writable()
    assert "secret" not in repr(s)
    monkeypatch.setenv("TTA_FOXGLOVE__REST_TOKEN", "")
    assert not FoxgloveSettings().foxglove.writable()  # compose passes an empty token when none is set
    for bad in ({"layers": ["nonsense"]}, {"layers": []}, {"camera_hz": 0}, {"jpeg_quality": 101},
                {"fuser_url": "fuser:8080"}, {"unknown": 1}):
        with pytest.raises(ValidationError):
            FoxgloveParams(**bad)  # type: ignore[arg-type]


def test_parameter_names_are_the_tree_paths_and_round_trip() -> None:
    body = Tunables().model_dump()
    flat = flatten(body)
    assert flat["fusion.mode"] == "weighted_mean" and flat["traversability.weights.slope"] == pytest.approx(1 / 3)
    assert flat["traversability.hard_veto"] is True and "class_scores.low_grass" in flat
    assert unflatten(flat) == body
    assert unflatten({"fusion.mode": "min"}) == {"fusion": {"mode": "min"}}


def test_the_fusers_refusal_is_reported_in_its_own_words() -> None:
    r = httpx.Response(422, json={"detail": [{"loc": ["body", "fusion"], "msg": "Value error, w_geometric + "
                                              "w_appearance must sum to 1 (got 1.2)", "type": "value_error"}]})
    assert fuser_message(r) == "fusion: Value error, w_geometric + w_appearance must sum to 1 (got 1.2)"
    assert fuser_message(httpx.Response(403, json={"detail": "invalid token"})) == "invalid token"
    assert fuser_message(httpx.Response(500, text="boom")) == "HTTP 500: boom"


def test_read_only_refuses_every_set_and_changes_nothing() -> None:
    statuses: list[tuple[str, bool]] = []
    c = Counters()
    p = TunableParameters(c, "http://127.0.0.1:1", None, 1.0, lambda m, e: statuses.append((m, e)))
    changed = p.update(3, Tunables().model_dump())
    assert len(changed) == len(flatten(Tunables().model_dump())) and p.version == 3
    assert p.update(2, {"fusion": {"mode": "min"}}) == []  # an older config is ignored
    from foxglove import Parameter

    out = p.set([Parameter("fusion.mode", value="max")])
    assert [(q.name, q.get_value()) for q in out] == [("fusion.mode", "weighted_mean")]
    assert c.get("params.refused.read_only") == 1 and statuses[-1][1] and "read-only" in statuses[-1][0]
    with pytest.raises(Refused):
        TunableParameters(c, "http://127.0.0.1:1", "t", 1.0, lambda m, e: None)._apply([Parameter("a", value=1)])


def test_topic_kinds() -> None:
    assert [topic_kind(t) for t in ("/tta/map/fused", "/tta/sensor/lidar/front", "/tta/sensor/camera/f/image",
                                    "/tta/semantic/front", "/tta/health", "/tf")] == [
        "map", "lidar", "camera", "semantic", "health", "tf"]


def test_tta_up_foxglove_starts_the_bridge_read_only_on_its_own_ports() -> None:
    a = parser().parse_args(["up", "--api", "127.0.0.1:9000", "--state-dir", "/tmp/x", "--foxglove"])
    c = {ch.name: ch for ch in build_children(a, "tok")}
    fx = c["foxglove"]
    assert fx.argv[1:] == ["-m", "services.foxglove"] and fx.live_url == "http://127.0.0.1:9004/livez"
    assert fx.env["TTA_HTTP__PORT"] == "9004" and fx.env["TTA_FOXGLOVE__PORT"] == "8765"
    assert fx.env["TTA_FOXGLOVE__HOST"] == "127.0.0.1" and fx.env["TTA_FOXGLOVE__FUSER_URL"] == "http://127.0.0.1:9000"
    assert "TTA_API_TOKEN" not in fx.env and "TTA_FOXGLOVE__REST_TOKEN" not in fx.env
    a = parser().parse_args(["up", "--state-dir", "/tmp/x", "--foxglove", "0.0.0.0:9765"])
    fx = {ch.name: ch for ch in build_children(a, "tok")}["foxglove"]
    assert (fx.env["TTA_FOXGLOVE__HOST"], fx.env["TTA_FOXGLOVE__PORT"]) == ("0.0.0.0", "9765")
    a = parser().parse_args(["up", "--state-dir", "/tmp/x"])
    assert "foxglove" not in {ch.name for ch in build_children(a, "tok")}


def test_the_layout_file_is_what_the_generator_writes() -> None:
    """config/foxglove-layout.json is regenerated with ``python -m tools.foxglove_layout``."""
    import json
    from pathlib import Path

    from tools.foxglove_layout import render

    path = Path(__file__).resolve().parents[2] / "config" / "foxglove-layout.json"
    assert path.read_text() == render()
    text = json.loads(path.read_text())
    blob = json.dumps(text)
    for topic in ("/tta/map/fused", "/tta/sensor/lidar/front", "/tta/sensor/camera/front/image", "/tta/semantic/rear",
                  "/tta/health"):
        assert topic in blob, topic
    assert '"panelType": "ThreeDee"' in blob and '"panelType": "Log"' in blob and '"panelType": "Image"' in blob


def test_the_rate_limit_is_a_token_bucket_with_bursts_of_two() -> None:
    b = Bucket(10.0)
    assert b.ready(0.0)
    b.take(0.0)
    b.take(0.0)  # two at once
    assert not b.ready(0.05) and b.wait_s(0.05) == pytest.approx(0.05)
    assert b.ready(0.1)
    b.take(0.1)
    sent = 0
    for i in range(1, 101):  # 100 Hz in for 1 s: 10 out, on average
        t = 0.1 + i * 0.01
        if b.ready(t):
            b.take(t)
            sent += 1
    assert 9 <= sent <= 11
    jittery = Bucket(10.0)  # a stream at the rate itself, with jitter, is never held back
    for t in (0.0, 0.095, 0.2, 0.29, 0.41, 0.5, 0.598):
        assert jittery.ready(t)
        jittery.take(t)
