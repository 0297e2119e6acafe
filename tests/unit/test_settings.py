"""Tunables validation (DESIGN.md sections 1 and 7) and service settings from the environment."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from common.settings import ServiceSettings, Tunables, apply_patch, merge_patch


def test_defaults_are_valid_and_follow_the_design() -> None:
    t = Tunables()
    assert t.fusion.mode == "weighted_mean" and t.fusion.w_geometric + t.fusion.w_appearance == 1.0
    assert t.class_scores.asphalt_road == 1.0 and t.class_scores.house == 0.0
    assert t.class_scores.low_grass == 0.5 and t.class_scores.mud == 0.2
    assert t.traversability.hard_veto is True
    assert len(t.class_score_table()) == 13


@pytest.mark.parametrize("patch", [
    {"traversability": {"weights": {"slope": 0.5}}},  # sums to 1.1667
    {"fusion": {"w_geometric": 0.7}},  # sums to 1.2
    {"traversability": {"step_critical_m": -0.1}},
    {"traversability": {"slope_critical_deg": 0}},
    {"traversability": {"roughness_critical_m": 0.0}},
    {"class_scores": {"mud": 1.5}},
    {"class_scores": {"sky": -0.1}},
    {"fusion": {"mode": "average"}},
    {"fusion": {"bogus": 1}},
    {"nonsense": {}},
    {"fusion": {"w_geometric": "a lot"}},
    {"segmenter": {"sparse_below": 0.6}},  # above dense_above
])
def test_invalid_updates_are_refused_and_change_nothing(patch: dict) -> None:
    t = Tunables()
    before = t.model_dump()
    with pytest.raises(ValidationError):
        apply_patch(t, patch)
    assert t.model_dump() == before


def test_weights_sum_tolerance_is_1e6() -> None:
    ok = apply_patch(Tunables(), {"fusion": {"w_geometric": 0.3 + 4e-7, "w_appearance": 0.7}})
    assert ok.fusion.w_geometric == pytest.approx(0.3000004)
    with pytest.raises(ValidationError):
        apply_patch(Tunables(), {"fusion": {"w_geometric": 0.3 + 5e-6, "w_appearance": 0.7}})


def test_a_valid_partial_update_keeps_the_other_values() -> None:
    t = apply_patch(Tunables(), {"traversability": {"step_critical_m": 0.25}, "fusion": {"mode": "min"}})
    assert t.traversability.step_critical_m == 0.25 and t.fusion.mode == "min"
    assert t.traversability.slope_critical_deg == Tunables().traversability.slope_critical_deg


def test_merge_patch_is_recursive_and_does_not_mutate() -> None:
    base = {"a": {"b": 1, "c": 2}, "d": 3}
    out = merge_patch(base, {"a": {"b": 5}})
    assert out == {"a": {"b": 5, "c": 2}, "d": 3} and base["a"]["b"] == 1


def test_service_settings_read_nested_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TTA_ROBOT", "husky")
    monkeypatch.setenv("TTA_ZENOH__CONNECT", '["tcp/127.0.0.1:9999"]')
    monkeypatch.setenv("TTA_STALE_AFTER_S", "0.8")
    s = ServiceSettings()
    assert s.robot == "husky" and s.zenoh.connect == ["tcp/127.0.0.1:9999"] and s.stale_after_s == 0.8
    assert s.zenoh.multicast_scouting is False


def test_robot_name_must_be_a_key_chunk(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TTA_ROBOT", "a/b")
    with pytest.raises(ValidationError):
        ServiceSettings()


@pytest.mark.parametrize(("patch", "field"), [
    ({"segmenter": {"min_dwell_s": 4e168}}, "min_dwell_s"),
    ({"appearance": {"min_evidence": 1e-172}}, "min_evidence"),
    ({"appearance": {"half_life_s": 1e-300}}, "half_life_s"),
])
def test_absurd_tunables_are_refused(patch: dict, field: str) -> None:
    from pydantic import ValidationError

    from common.settings import Tunables, apply_patch

    with pytest.raises(ValidationError, match=field):
        apply_patch(Tunables(), patch)
