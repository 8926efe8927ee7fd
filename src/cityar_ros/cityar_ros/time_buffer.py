"""Recent values by stamp, for the nearest-in-time lookup a node does when it pairs two streams
(a camera frame with the pose or the orientation at its stamp).

Stamps are integer nanoseconds of one clock (the messages' header stamps).
"""

from __future__ import annotations

import bisect
from collections import deque
from typing import Generic, TypeVar

T = TypeVar("T")


class StampedBuffer(Generic[T]):
    """Values ordered by stamp (ns), oldest first.

    Keeps the values within ``horizon_ns`` of the newest stamp (None: no time bound) and at most
    ``maxlen`` of them (None: no count bound), dropping the oldest. A value older than the newest
    but not older than every value kept (a late message) is put in its place; one older than
    every value kept means the stream went back in time (a replay restarted): the buffer starts
    over with it rather than mix two timelines.
    """

    def __init__(self, horizon_ns: int | None = None, maxlen: int | None = None) -> None:
        self.horizon_ns = horizon_ns
        self.maxlen = maxlen
        self._stamps: deque[int] = deque()
        self._values: deque[T] = deque()

    def __len__(self) -> int:
        return len(self._stamps)

    def add(self, stamp_ns: int, value: T) -> None:
        if not self._stamps or stamp_ns >= self._stamps[-1]:
            self._stamps.append(stamp_ns)
            self._values.append(value)
        elif stamp_ns < self._stamps[0]:
            self._stamps.clear()
            self._values.clear()
            self._stamps.append(stamp_ns)
            self._values.append(value)
        else:
            # After the values of the same stamp: they keep their arrival order.
            i = bisect.bisect_right(self._stamps, stamp_ns)
            self._stamps.insert(i, stamp_ns)
            self._values.insert(i, value)
        newest = self._stamps[-1]
        while (self.maxlen is not None and len(self._stamps) > self.maxlen) or (
            self.horizon_ns is not None and self._stamps[0] < newest - self.horizon_ns
        ):
            self._stamps.popleft()
            self._values.popleft()

    def nearest(self, stamp_ns: int, max_gap_ns: int | None = None) -> tuple[int, T] | None:
        """(stamp, value) nearest ``stamp_ns`` (the older one of two equally near); None when
        empty or when it is more than ``max_gap_ns`` away (None: any distance)."""
        if not self._stamps:
            return None
        i = bisect.bisect_left(self._stamps, stamp_ns)
        best = min(
            (j for j in (i - 1, i) if 0 <= j < len(self._stamps)),
            key=lambda j: abs(self._stamps[j] - stamp_ns),
        )
        if max_gap_ns is not None and abs(self._stamps[best] - stamp_ns) > max_gap_ns:
            return None
        return self._stamps[best], self._values[best]

    def within(self, stamp_ns: int, half_window_ns: int) -> list[tuple[int, T]]:
        """(stamp, value) of every value within ±``half_window_ns`` of ``stamp_ns``, oldest
        first."""
        start = bisect.bisect_left(self._stamps, stamp_ns - half_window_ns)
        end = bisect.bisect_right(self._stamps, stamp_ns + half_window_ns)
        return [(self._stamps[i], self._values[i]) for i in range(start, end)]

    def latest(self) -> tuple[int, T] | None:
        """(stamp, value) of the newest value; None when empty."""
        return (self._stamps[-1], self._values[-1]) if self._stamps else None

    def newest_stamp_ns(self) -> int | None:
        """The newest stamp; None when empty."""
        return self._stamps[-1] if self._stamps else None
