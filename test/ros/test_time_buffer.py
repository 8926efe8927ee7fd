"""StampedBuffer: nearest in time, horizon and count bounds, late values, replays restarting."""

from __future__ import annotations

from cityar_ros.time_buffer import StampedBuffer


def test_nearest_value_within_the_gap() -> None:
    buffer: StampedBuffer[str] = StampedBuffer()
    assert buffer.nearest(0) is None and buffer.latest() is None
    assert buffer.newest_stamp_ns() is None and len(buffer) == 0
    for stamp in (100, 200, 300):
        buffer.add(stamp, f"v{stamp}")
    assert buffer.nearest(240, 50) == (200, "v200")
    assert buffer.nearest(260, 50) == (300, "v300")
    assert buffer.nearest(250) == (200, "v200")  # equally near: the older one
    assert buffer.nearest(10, 50) is None and buffer.nearest(400, 50) is None
    assert buffer.nearest(10_000) == (300, "v300")  # no gap given: any distance
    assert buffer.latest() == (300, "v300") and buffer.newest_stamp_ns() == 300


def test_values_older_than_the_horizon_fall_out() -> None:
    buffer: StampedBuffer[int] = StampedBuffer(horizon_ns=1_000)
    for stamp in (100, 200, 300):
        buffer.add(stamp, stamp)
    buffer.add(1_250, 1_250)
    assert len(buffer) == 2 and buffer.nearest(100, 50) is None
    assert buffer.nearest(300, 0) == (300, 300)


def test_at_most_maxlen_values_are_kept() -> None:
    buffer: StampedBuffer[int] = StampedBuffer(maxlen=3)
    for stamp in range(0, 50, 10):
        buffer.add(stamp, stamp)
    assert len(buffer) == 3
    assert buffer.nearest(0) == (20, 20)


def test_a_late_value_goes_in_its_place() -> None:
    buffer: StampedBuffer[str] = StampedBuffer(horizon_ns=1_000)
    for stamp in (100, 300, 400):
        buffer.add(stamp, f"v{stamp}")
    buffer.add(200, "late")
    assert buffer.nearest(210, 20) == (200, "late")
    assert buffer.latest() == (400, "v400")
    assert [s for s, _ in buffer.within(250, 150)] == [100, 200, 300, 400]
    buffer.add(300, "again")  # the same stamp twice: both kept, in arrival order
    assert buffer.within(300, 0) == [(300, "v300"), (300, "again")]


def test_a_replay_that_goes_back_in_time_restarts_the_buffer() -> None:
    buffer: StampedBuffer[int] = StampedBuffer(horizon_ns=1_000)
    for stamp in (1_000, 1_500, 2_000):
        buffer.add(stamp, stamp)
    buffer.add(50, 50)
    assert len(buffer) == 1
    assert buffer.nearest(2_000, 10) is None and buffer.nearest(50, 0) == (50, 50)
    assert buffer.newest_stamp_ns() == 50


def test_within_a_window_oldest_first() -> None:
    buffer: StampedBuffer[int] = StampedBuffer()
    for stamp in range(0, 100, 10):
        buffer.add(stamp, stamp)
    assert [s for s, _ in buffer.within(50, 20)] == [30, 40, 50, 60, 70]
    assert buffer.within(500, 20) == []
