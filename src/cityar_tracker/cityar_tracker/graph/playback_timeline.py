"""The bag player's timeline: when a message recorded at a bag time is due on the wall clock, and
which bag time `/clock` carries at a wall-clock instant, at a playback rate (``--rate``).

Bag times are the recording's log times (int ns); wall times are ``time.monotonic()`` seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

from cityar_tracker.errors import TrackerError


@dataclass(frozen=True)
class PlaybackTimeline:
    """One pass through a bag: the bag time ``start_bag_ns`` goes out at the wall time
    ``start_wall_s``; bag time then runs ``rate`` times as fast as the wall clock."""

    start_bag_ns: int
    start_wall_s: float
    rate: float

    def __post_init__(self) -> None:
        if not self.rate > 0:
            raise TrackerError(f"playback rate must be > 0, got {self.rate}")

    def due_wall_s(self, bag_ns: int) -> float:
        """The wall time (monotonic s) the message recorded at ``bag_ns`` is due."""
        return self.start_wall_s + (bag_ns - self.start_bag_ns) / 1e9 / self.rate

    def bag_ns_at(self, wall_s: float) -> int:
        """The bag time (ns) the playback has reached at the wall time ``wall_s``; the start
        before it began."""
        return self.start_bag_ns + max(0, round((wall_s - self.start_wall_s) * self.rate * 1e9))


class ClockSequence:
    """The bag times `/clock` publishes: never backwards within a pass (a message's own stamp
    and the ticks between messages interleave), again from the start after a :meth:`restart`
    (``--loop``). A tick goes out once per ``period_s`` of wall time, also while the bag time
    stands still (before the first message, after the last: a node started late still gets a
    time); a message's time whenever it is newer than the last one sent."""

    def __init__(self, period_s: float) -> None:
        if not period_s > 0:
            raise TrackerError(f"/clock period must be > 0 s, got {period_s}")
        self.period_s = period_s
        self._last_ns: int | None = None
        self._last_sent_wall_s = float("-inf")

    def restart(self) -> None:
        """A new pass: the next time goes out even when it is earlier than the last one."""
        self._last_ns = None

    def on_message(self, bag_ns: int, wall_s: float) -> int | None:
        """The time to publish before a message recorded at ``bag_ns`` at the wall time
        ``wall_s``; None when the clock is already there."""
        if self._last_ns is not None and bag_ns <= self._last_ns:
            return None
        return self._sent(bag_ns, wall_s)

    def on_tick(self, bag_ns: int, wall_s: float) -> int | None:
        """The time to publish at a tick while waiting (``bag_ns``: the timeline's time at
        ``wall_s``, never taken back behind a message's); None within a period of the last."""
        if wall_s - self._last_sent_wall_s < self.period_s:
            return None
        return self._sent(bag_ns if self._last_ns is None else max(bag_ns, self._last_ns), wall_s)

    def _sent(self, bag_ns: int, wall_s: float) -> int:
        self._last_ns = bag_ns
        self._last_sent_wall_s = wall_s
        return bag_ns
