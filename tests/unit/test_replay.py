"""``tta replay``'s schedule: bag stamps -> send offsets at a rate, over loop passes (pure, no sleeping)."""

from __future__ import annotations

import pytest

from tools.replay import Stats, loop_span_ns, schedule, send_offset

MS = 1_000_000
STAMPS = [1_000 * MS, 1_010 * MS, 1_030 * MS, 1_100 * MS]  # gaps 10, 20, 70 ms


def test_offsets_are_the_bag_gaps_divided_by_the_rate() -> None:
    assert schedule(STAMPS, 1.0) == pytest.approx([0.0, 0.010, 0.030, 0.100])
    assert schedule(STAMPS, 2.0) == pytest.approx([0.0, 0.005, 0.015, 0.050])
    assert schedule(STAMPS, 0.5) == pytest.approx([0.0, 0.020, 0.060, 0.200])


def test_rate_zero_sends_everything_at_once() -> None:
    assert schedule(STAMPS, 0.0, passes=3) == [0.0] * 12


def test_loop_starts_the_next_pass_one_median_gap_after_the_last_message() -> None:
    assert loop_span_ns(STAMPS) == 120 * MS  # 100 ms of bag + the median gap 20 ms
    got = schedule(STAMPS, 4.0, passes=2)
    assert got == pytest.approx([0.0, 0.0025, 0.0075, 0.025, 0.030, 0.0325, 0.0375, 0.055])
    assert got == sorted(got)


def test_degenerate_bags() -> None:
    assert schedule([], 1.0) == []
    assert loop_span_ns([5]) == 0 and schedule([5], 1.0, passes=2) == [0.0, 0.0]
    assert send_offset(3 * MS, 1 * MS, 1.0, pass_index=2, span_ns=10 * MS) == pytest.approx(0.022)


def test_summary_is_one_line_with_counts_by_kind_and_reason() -> None:
    s = Stats(read=9)
    s.published.update({"points": 2, "odometry": 3})
    s.skipped.update({"/chatter": 2})
    s.rejected.update({"cdr": 1})
    assert s.summary() == ("replay: read 9, published 5 (odometry 3, points 2), skipped 2, rejected 1 (cdr 1); "
                           "skipped topics: /chatter (2)")
    assert "\n" not in s.summary()
