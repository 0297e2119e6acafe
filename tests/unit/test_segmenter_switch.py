"""The density switch on scripted density sequences: thresholds, hysteresis, dwell, live tunables."""

from __future__ import annotations

import pytest

from common.settings import SegmenterTunables
from services.segmenter.core import tier_for
from services.segmenter.switch import DensitySwitch, target_tier

T = SegmenterTunables(dense_above=0.5, sparse_below=0.25, hysteresis=0.03, min_dwell_s=1.0)


def run(sw: DensitySwitch, densities: list[float], dt_s: float = 0.1) -> list[str]:
    return [sw.update(d, i * dt_s) for i, d in enumerate(densities)]


@pytest.mark.parametrize(("d", "tier"), [(0.0, "sparse"), (0.24, "sparse"), (0.25, "moderate"), (0.5, "moderate"),
                                         (0.51, "dense"), (1.0, "dense")])
def test_tier_for_is_the_plain_threshold_rule(d: float, tier: str) -> None:
    assert tier_for(d, T) == tier


def test_thresholds_come_from_the_tunables() -> None:
    t = SegmenterTunables(dense_above=0.8, sparse_below=0.1, hysteresis=0.0, min_dwell_s=0.0)
    assert [tier_for(d, t) for d in (0.05, 0.5, 0.85)] == ["sparse", "moderate", "dense"]
    assert run(DensitySwitch(t), [0.05, 0.5, 0.85, 0.5, 0.05], dt_s=1.0) == [
        "sparse", "moderate", "dense", "moderate", "sparse"]


def test_hysteresis_band_needs_the_density_clearly_past_the_boundary() -> None:
    assert target_tier(0.27, "sparse", T) == "sparse"  # inside the band above 0.25
    assert target_tier(0.28, "sparse", T) == "moderate"
    assert target_tier(0.23, "moderate", T) == "moderate"  # inside the band below 0.25
    assert target_tier(0.21, "moderate", T) == "sparse"
    assert target_tier(0.52, "moderate", T) == "moderate"
    assert target_tier(0.54, "moderate", T) == "dense"
    assert target_tier(0.48, "dense", T) == "dense"
    assert target_tier(0.46, "dense", T) == "moderate"
    assert target_tier(0.9, "sparse", T) == "dense"  # past both boundaries: one step
    assert target_tier(0.1, "dense", T) == "sparse"


def test_flapping_at_a_boundary_is_suppressed() -> None:
    no_dwell = T.model_copy(update={"min_dwell_s": 0.0})
    noisy = [0.24, 0.26, 0.24, 0.27, 0.23, 0.26, 0.24, 0.26] * 5  # +-0.02 around sparse_below
    tiers = run(DensitySwitch(no_dwell), noisy)
    assert set(tiers) == {"sparse"}
    # Without hysteresis the same sequence flips on every frame.
    plain = run(DensitySwitch(no_dwell.model_copy(update={"hysteresis": 0.0})), noisy)
    assert sum(a != b for a, b in zip(plain, plain[1:], strict=False)) >= 30


def test_min_dwell_holds_a_new_tier() -> None:
    sw = DensitySwitch(T)
    seq = [0.1, 0.4, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]  # 0.1 s apart
    tiers = run(sw, seq)
    assert tiers[1] == "moderate"  # the first change is immediate
    first_back = tiers.index("sparse", 2)
    assert first_back * 0.1 - 0.1 >= T.min_dwell_s - 1e-9  # held for min_dwell_s after the change at t=0.1
    assert all(t == "moderate" for t in tiers[1:first_back])
    assert sw.switches == 2


def test_dwell_respected_on_a_long_alternating_sequence() -> None:
    sw = DensitySwitch(T)
    changes, last = [], "sparse"
    for i in range(200):  # density alternates sparse/dense every frame at 10 Hz
        tier = sw.update(0.9 if i % 2 else 0.05, i * 0.1)
        if tier != last:
            changes.append(i * 0.1)
            last = tier
    gaps = [b - a for a, b in zip(changes, changes[1:], strict=False)]
    assert changes and min(gaps) >= T.min_dwell_s - 1e-9
    assert len(changes) <= 20 + 1


def test_steady_changes_follow_the_scene() -> None:
    sw = DensitySwitch(T)
    seq = [0.1] * 20 + [0.4] * 20 + [0.7] * 20 + [0.4] * 20 + [0.1] * 20
    tiers = run(sw, seq, dt_s=0.2)
    assert tiers[19] == "sparse" and tiers[39] == "moderate" and tiers[59] == "dense"
    assert tiers[79] == "moderate" and tiers[99] == "sparse"
    assert sw.switches == 4


def test_replaced_tunables_apply_at_the_next_update() -> None:
    sw = DensitySwitch(T.model_copy(update={"min_dwell_s": 0.0}))
    assert sw.update(0.4, 0.0) == "moderate"
    sw.tunables = SegmenterTunables(dense_above=0.35, sparse_below=0.2, hysteresis=0.0, min_dwell_s=0.0)
    assert sw.update(0.4, 0.1) == "dense"
