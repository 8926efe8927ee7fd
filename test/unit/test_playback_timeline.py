"""The player's timeline and /clock sequence on plain numbers: due times scale with the rate, the
clock never runs backwards within a pass, ticks are spaced by their period, a loop restarts."""

from __future__ import annotations

from itertools import pairwise

import pytest

from cityar_tracker.errors import TrackerError
from cityar_tracker.graph.playback_timeline import ClockSequence, PlaybackTimeline

T0_NS = 1_700_000_000_000_000_000


@pytest.mark.parametrize("rate", [0.5, 1.0, 2.0, 10.0])
def test_due_times_keep_the_recorded_gaps_divided_by_the_rate(rate: float) -> None:
    timeline = PlaybackTimeline(T0_NS, 100.0, rate)
    stamps = [T0_NS, T0_NS + 10_000_000, T0_NS + 200_000_000, T0_NS + 3_000_000_000]
    due = [timeline.due_wall_s(t) for t in stamps]
    assert due[0] == 100.0
    for (a, b), (da, db) in zip(pairwise(stamps), pairwise(due), strict=True):
        assert db - da == pytest.approx((b - a) / 1e9 / rate, abs=1e-9)
    # The clock at a message's due time is that message's time.
    for t, d in zip(stamps, due, strict=True):
        assert abs(timeline.bag_ns_at(d) - t) <= 1


def test_the_clock_stands_at_the_start_before_the_playback_began() -> None:
    timeline = PlaybackTimeline(T0_NS, 100.0, 2.0)
    assert timeline.bag_ns_at(99.0) == T0_NS
    assert timeline.bag_ns_at(101.5) == T0_NS + 3_000_000_000


@pytest.mark.parametrize("rate", [0.0, -1.0, float("nan")])
def test_a_rate_that_is_not_positive_is_refused(rate: float) -> None:
    with pytest.raises(TrackerError, match="rate must be > 0"):
        PlaybackTimeline(T0_NS, 0.0, rate)


def test_messages_and_ticks_interleave_without_going_back() -> None:
    clock = ClockSequence(period_s=0.01)
    assert clock.on_message(T0_NS, 0.0) == T0_NS
    assert clock.on_message(T0_NS, 0.0) is None  # a second message with the same stamp
    # Within the period no tick; after it the timeline's time.
    assert clock.on_tick(T0_NS + 5_000_000, 0.005) is None
    assert clock.on_tick(T0_NS + 10_000_000, 0.010) == T0_NS + 10_000_000
    assert clock.on_message(T0_NS + 12_000_000, 0.012) == T0_NS + 12_000_000
    # A tick whose timeline time lags the last message's (rounding) repeats that time.
    assert clock.on_tick(T0_NS + 11_999_999, 0.030) == T0_NS + 12_000_000
    assert clock.on_message(T0_NS + 11_000_000, 0.031) is None


def test_ticks_repeat_a_standing_time_once_a_period() -> None:
    clock = ClockSequence(period_s=0.01)
    sent = [clock.on_tick(T0_NS, i * 0.004) for i in range(10)]
    assert [s for s in sent if s is not None] == [T0_NS] * 4  # at 0, 12, 24, 36 ms


def test_a_restart_goes_back_to_the_start() -> None:
    clock = ClockSequence(period_s=0.01)
    clock.on_message(T0_NS + 5_000_000_000, 0.0)
    assert clock.on_message(T0_NS, 0.001) is None
    clock.restart()
    assert clock.on_message(T0_NS, 0.002) == T0_NS


def test_a_period_that_is_not_positive_is_refused() -> None:
    with pytest.raises(TrackerError, match="period must be > 0"):
        ClockSequence(period_s=0.0)
