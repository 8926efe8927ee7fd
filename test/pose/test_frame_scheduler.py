"""The absolute pose node's frame scheduling on plain stamps: frames wait for the orientation,
the rate counts data time, the newest ready frame wins, the fix budget and the turn rate gate
fixes and tracking, and the σ trigger re-detects whatever the rate."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from cityar_tracker.absolute_pose.frame_scheduler import (
    Action,
    FrameScheduler,
    SchedulerConfig,
    Skip,
)
from cityar_tracker.orientation.orientation_buffer import OrientationBuffer

MS = 1_000_000  # ns
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])  # w x y z
CONFIG = SchedulerConfig(rate_hz=10.0)


def _scheduler(config: SchedulerConfig = CONFIG, camera_known: bool = True) -> FrameScheduler:
    scheduler: FrameScheduler[str] = FrameScheduler(config, OrientationBuffer())
    scheduler.camera_known = camera_known
    return scheduler


def _about_z(angle_rad: float) -> np.ndarray:
    return np.array([math.cos(angle_rad / 2), 0.0, 0.0, math.sin(angle_rad / 2)])


def _hear(scheduler: FrameScheduler, stamps_ms: range, turn_rad_per_s: float = 0.0) -> None:
    """Orientation samples at the stamps, each arriving at its stamp's wall time, turning about
    z at ``turn_rad_per_s``; the queue stays empty (asserted)."""
    for t_ms in stamps_ms:
        got = scheduler.add_orientation(
            t_ms * MS, _about_z(turn_rad_per_s * t_ms / 1e3), t_ms / 1e3
        )
        assert got is None


def test_a_frame_waits_until_the_orientation_reaches_its_stamp() -> None:
    scheduler = _scheduler()
    _hear(scheduler, range(0, 30, 10))
    assert scheduler.add_frame("frame", 30 * MS, 0.025) is None
    assert len(scheduler) == 1
    decision = scheduler.add_orientation(30 * MS, LEVEL, 0.03)
    assert decision is not None and decision.frame == "frame" and decision.stamp_ns == 30 * MS
    assert decision.action is Action.FIX and decision.track and decision.trigger == "rate"
    assert len(scheduler) == 0


def test_a_silent_orientation_stream_is_not_waited_for() -> None:
    scheduler = _scheduler()
    _hear(scheduler, range(0, 50, 10))  # heard last at 0.04 s, its newest stamp 40 ms
    assert scheduler.add_frame("early", 60 * MS, 0.5) is None
    decision = scheduler.add_frame("late", 70 * MS, 1.5)  # 1.46 s of silence
    assert decision is not None and decision.frame == "late" and decision.action is Action.FIX
    assert len(scheduler) == 0
    # Let through, a frame farther from every orientation sample is not used.
    decision = scheduler.add_frame("stale", 200 * MS, 2.0)
    assert decision is not None and decision.skip is Skip.NO_ORIENTATION


def test_a_frame_goes_at_once_when_no_orientation_was_ever_heard() -> None:
    decision = _scheduler().add_frame("frame", 10 * MS, 0.0)
    assert decision is not None and decision.action is Action.FIX


def test_without_a_rate_or_a_sigma_trigger_no_frame_is_queued() -> None:
    scheduler = _scheduler(SchedulerConfig())
    assert scheduler.add_frame("frame", 0, 0.0) is None
    assert len(scheduler) == 0


def test_the_rate_limits_the_runs_by_data_time_not_wall_time() -> None:
    scheduler = _scheduler(replace(CONFIG, rate_hz=2.0))
    # A bag replayed fast: eleven frames 100 ms apart arrive at one wall time.
    actions = [scheduler.add_frame(str(i), i * 100 * MS, 0.0).action for i in range(11)]
    assert [i for i, a in enumerate(actions) if a is Action.FIX] == [0, 5, 10]
    assert {a for i, a in enumerate(actions) if i % 5} == {Action.SKIP}
    # Replayed slowly: 100 ms of data later, however long after, is still too soon.
    decision = scheduler.add_frame("slow", 1100 * MS, 100.0)
    assert decision is not None and decision.skip is Skip.NOT_DUE


def test_the_newest_ready_frame_wins_and_older_ready_frames_are_dropped() -> None:
    scheduler = _scheduler()
    _hear(scheduler, range(0, 10, 10))
    for t_ms in (10, 20, 30, 50):
        assert scheduler.add_frame(f"{t_ms} ms", t_ms * MS, t_ms / 1e3) is None
    decision = scheduler.add_orientation(30 * MS, LEVEL, 0.03)
    assert decision is not None and decision.frame == "30 ms"
    assert len(scheduler) == 1  # the 50 ms frame still waits; the 10 and 20 ms ones are gone
    assert scheduler.add_orientation(40 * MS, LEVEL, 0.04) is None


def test_the_fix_budget_stops_fixes_but_not_tracking() -> None:
    scheduler = _scheduler(replace(CONFIG, max_fixes=2))
    actions = []
    for i, found in enumerate((True, False, True, None)):
        decision = scheduler.add_frame(str(i), i * 1000 * MS, float(i))
        actions.append(decision.action)
        if found is not None:
            scheduler.count_fix(found)
    # A fix that finds no door costs nothing of the budget.
    assert actions == [Action.FIX, Action.FIX, Action.FIX, Action.TRACK]
    assert scheduler.fixes == 2
    untracked = _scheduler(replace(CONFIG, max_fixes=1, edge_tracking=False))
    untracked.add_frame("first", 0, 0.0)
    untracked.count_fix(True)
    decision = untracked.add_frame("second", 1000 * MS, 1.0)
    assert decision is not None and decision.skip is Skip.NOTHING_WANTED


@pytest.mark.parametrize(
    ("turn_rad_per_s", "max_turn_rate", "fix", "track"),
    [
        (0.2, 0.3, True, True),
        (0.5, 0.3, False, True),  # too fast for a fix, tracked
        (1.5, 0.3, False, False),  # too fast even for the edges
        (0.5, 0.0, True, True),  # 0: the fix's turn gate is off
    ],
)
def test_a_fast_turn_skips_the_fix_and_above_the_tracking_turn_rate_the_tracking(
    turn_rad_per_s: float, max_turn_rate: float, fix: bool, track: bool
) -> None:
    config = replace(
        CONFIG, max_turn_rate_rad_per_s=max_turn_rate, tracking_max_turn_rate_rad_per_s=1.0
    )
    scheduler = _scheduler(config)
    _hear(scheduler, range(0, 110, 10), turn_rad_per_s)
    decision = scheduler.add_frame("frame", 50 * MS, 0.1)
    assert decision is not None
    assert decision.turn_rate_rad_per_s == pytest.approx(turn_rad_per_s)
    assert (decision.fix, decision.track) == (fix, track)
    assert (decision.skip is Skip.NOTHING_WANTED) == (not fix and not track)


def _frame_waiting_for_a_silent_stream() -> FrameScheduler:
    """Rate 0.5 Hz, σ trigger at 0.3 m: a fix on the frame at 0 s, then a frame at 100 ms that
    waits for an orientation stream gone silent after 90 ms."""
    scheduler = _scheduler(replace(CONFIG, rate_hz=0.5, max_position_sigma_m=0.3))
    _hear(scheduler, range(0, 10, 10))
    assert scheduler.add_frame("first", 0, 0.0).action is Action.FIX
    scheduler.estimated(0.0)
    _hear(scheduler, range(10, 100, 10))
    assert scheduler.add_frame("waiting", 100 * MS, 0.1) is None
    return scheduler


def test_the_sigma_trigger_ignores_the_rate() -> None:
    decision = _frame_waiting_for_a_silent_stream().fused_sigma(0.5, 1.5)
    assert decision is not None and decision.frame == "waiting"
    assert decision.action is Action.FIX
    assert decision.trigger == "fused position sigma 0.50 m"
    # The same frames released by a camera frame: 110 ms after the last fix is not due.
    decision = _frame_waiting_for_a_silent_stream().add_frame("next", 110 * MS, 1.5)
    assert decision is not None and decision.frame == "next" and decision.skip is Skip.NOT_DUE


def test_the_sigma_trigger_needs_a_grown_sigma_and_the_interval_since_the_last_estimate() -> None:
    scheduler = _frame_waiting_for_a_silent_stream()
    assert scheduler.fused_sigma(0.2, 1.5) is None
    scheduler.estimated(1.0)  # a requested fix
    assert scheduler.fused_sigma(0.5, 1.5) is None
    assert len(scheduler) == 1
    decision = scheduler.fused_sigma(0.5, 2.0)
    assert decision is not None and decision.frame == "waiting"
    off = _scheduler(replace(CONFIG, max_position_sigma_m=0.0))
    _hear(off, range(0, 10, 10))
    assert off.add_frame("waiting", 100 * MS, 0.1) is None
    assert off.fused_sigma(100.0, 10.0) is None
    assert len(off) == 1


def test_no_frame_is_used_before_a_camera_model_is_known_nor_counts_as_used() -> None:
    scheduler = _scheduler(replace(CONFIG, rate_hz=2.0), camera_known=False)
    decision = scheduler.add_frame("blind", 0, 0.0)
    assert decision is not None and decision.skip is Skip.NO_CAMERA
    scheduler.camera_known = True
    decision = scheduler.add_frame("seen", 100 * MS, 0.1)
    assert decision is not None and decision.action is Action.FIX
