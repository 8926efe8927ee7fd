"""Online estimate of a sensor stream's sample rate from its stamps (integer ns).

Phones and browsers do not stream at the rate a filter is configured for: a browser's
``devicemotion`` comes at 50-60 Hz, Android's "game" delay at about 50 Hz, its fastest at
100-500 Hz; stamps jitter, samples are lost, repeat or come out of order, and a restarted app or
a replayed recording starts its stamps over. ``SampleRateEstimator`` takes the stamps as they
come, says of each whether it is the stream's next sample (``Stamp``), and estimates the nominal
period from the intervals between the accepted ones:

- the median of the last ``window`` intervals picks the typical interval: a lost sample's double
  interval, a stall, and the bunched stamps of a delayed burst are outliers to it;
- the estimate is the mean of the intervals within ``interval_band`` of that median (the
  jittered ones): the mean resolves what the median cannot on stamps quantised to 1 ms (60 Hz:
  16 and 17 ms intervals);
- snapped to a usual rate (``USUAL_RATES_HZ``) within ``snap_fraction``, so that a stream at its
  nominal rate gets exactly that rate and a report does not wobble in the last digit;
- computed every ``update_every`` intervals from the last ``window`` (fewer at the start). The
  rate in effect (``rate_hz``) starts at the caller's guess and follows the estimate when the
  two differ by more than ``change_fraction``, so a consumer that rebuilds its filters on a
  change (the orientation filter's VQF) does not on every wobble of the estimate; and once, when
  the first full window is in (``settled``), it takes that estimate whatever the difference: an
  early one corrects a wrong guess within ``update_every`` intervals, but with 20 % jitter and
  10 % lost samples it may be 10 % off, a full window's 5 %.

Stamps: equal to the newest accepted one, a duplicate; before it, out of order (both ignored and
counted). One more than ``restart_back_ns`` before it is a restart candidate: when the next stamp
follows it within ``restart_back_ns`` the stream started over (``Stamp.RESTART``): the window is
emptied and the estimate settles anew, the rate in effect kept until then. Asking for a second
stamp keeps one corrupt stamp (0, another clock) from throwing the estimate away.
"""

from __future__ import annotations

import bisect
import enum
from collections import deque
from dataclasses import dataclass

# Rates (Hz) sensor APIs are asked for and deliver: Android's delays (game 50, fastest 100-500),
# browsers (60), iOS (100), the simulator (200 IMU, 50 magnetometer).
USUAL_RATES_HZ = (10.0, 20.0, 25.0, 30.0, 50.0, 60.0, 100.0, 120.0, 200.0, 250.0, 400.0, 500.0)


class Stamp(enum.Enum):
    """What a stamp is to the stream."""

    FIRST = "first"  # the stream's first stamp: no interval yet
    NEXT = "next"  # after the newest accepted one: its interval counts
    RESTART = "restart"  # the first stamp of a stream that started over: no interval
    DUPLICATE = "duplicate"  # equal to the newest accepted stamp: ignored
    OUT_OF_ORDER = "out_of_order"  # before the newest accepted stamp: ignored

    @property
    def accepted(self) -> bool:
        return self in (Stamp.FIRST, Stamp.NEXT, Stamp.RESTART)


@dataclass(frozen=True)
class SampleRateConfig:
    """Tuning; counts are intervals, fractions relative to the rate, times in ns."""

    window: int = 64
    # A re-estimate sorts the window: every 16 intervals keeps that a small share of a stamp's cost.
    update_every: int = 16
    # The intervals averaged, as multiples of the median: jitter of up to ±50 % stays in, a lost
    # sample (2×) and the near-zero intervals of a burst stay out.
    interval_band: tuple[float, float] = (0.5, 1.5)
    snap_fraction: float = 0.03
    change_fraction: float = 0.1
    restart_back_ns: int = 1_000_000_000


# The magnetometer readings the orientation filter sees ride on IMU samples, stamped with the
# carrying sample's stamp: quantised to the IMU period, so when the IMU is only a little faster
# (60 Hz under a 50 Hz magnetometer) one interval in a few is a double one, and it is as much
# the rate as the single ones. The band keeps it; only stalls (> 5× the median) stay out.
CARRIED_STREAM = SampleRateConfig(interval_band=(0.0, 5.0))


@dataclass
class StampCounts:
    """Stamps ignored (``duplicate``, ``out_of_order``) and restarts seen."""

    duplicate: int = 0
    out_of_order: int = 0
    restart: int = 0


def snap_rate_hz(rate_hz: float, fraction: float) -> float:
    """``rate_hz`` replaced by the nearest of ``USUAL_RATES_HZ`` when within ``fraction`` of it."""
    nearest = min(USUAL_RATES_HZ, key=lambda r: abs(r - rate_hz))
    return nearest if abs(rate_hz - nearest) <= fraction * nearest else rate_hz


def is_material_change(old_hz: float, new_hz: float, fraction: float) -> bool:
    """True when ``new_hz`` differs from ``old_hz`` by more than ``fraction`` of ``old_hz``."""
    return abs(new_hz - old_hz) > fraction * old_hz


class SampleRateEstimator:
    """One stream's rate: feed every stamp to ``add`` in arrival order. ``rate_hz`` is the rate
    in effect (``initial_rate_hz`` until an estimate moves it; ``guessed`` until then),
    ``measured_hz`` the latest estimate (None before the first), ``settled`` True once a full
    window is in since the start or the last restart, ``changed`` True right after the ``add``
    that moved the rate in effect or settled the estimate."""

    def __init__(self, initial_rate_hz: float, config: SampleRateConfig | None = None) -> None:
        self.config = config or SampleRateConfig()
        self.rate_hz = float(initial_rate_hz)
        self.guessed = True
        self.measured_hz: float | None = None
        self.settled = False
        self.changed = False
        self.counts = StampCounts()
        self._intervals: deque[int] = deque(maxlen=self.config.window)
        self._newest_ns: int | None = None
        self._restart_candidate_ns: int | None = None
        self._since_estimate = 0
        self._shortest_ns: int | None = None

    @property
    def period_s(self) -> float:
        """The period in effect (s)."""
        return 1.0 / self.rate_hz

    @property
    def shortest_interval_ns(self) -> int | None:
        """The shortest accepted interval since the start or the last restart (ns)."""
        return self._shortest_ns

    def add(self, stamp_ns: int) -> Stamp:
        """The next stamp of the stream (ns), in arrival order."""
        self.changed = False
        stamp_ns = int(stamp_ns)
        newest = self._newest_ns
        if newest is None:
            self._newest_ns = stamp_ns
            return Stamp.FIRST
        if stamp_ns > newest:
            self._restart_candidate_ns = None
            self._take_interval(stamp_ns - newest)
            self._newest_ns = stamp_ns
            return Stamp.NEXT
        if stamp_ns == newest:
            self.counts.duplicate += 1
            return Stamp.DUPLICATE
        back = self.config.restart_back_ns
        candidate = self._restart_candidate_ns
        if candidate is not None and candidate < stamp_ns <= candidate + back:
            self._restart()
            self._newest_ns = stamp_ns
            self.counts.restart += 1
            return Stamp.RESTART
        # Only a stamp far back may start a restart; a near one (a reordered sample) may not.
        self._restart_candidate_ns = stamp_ns if newest - stamp_ns > back else None
        self.counts.out_of_order += 1
        return Stamp.OUT_OF_ORDER

    def _restart(self) -> None:
        self._intervals.clear()
        self._restart_candidate_ns = None
        self._since_estimate = 0
        self._shortest_ns = None
        self.settled = False

    def _take_interval(self, interval_ns: int) -> None:
        self._intervals.append(interval_ns)
        if self._shortest_ns is None or interval_ns < self._shortest_ns:
            self._shortest_ns = interval_ns
        self._since_estimate += 1
        if self._since_estimate >= self.config.update_every:
            self._since_estimate = 0
            self._estimate()

    def _estimate(self) -> None:
        c = self.config
        # Plain Python on 64 sorted ints: numpy's per-call overhead is most of a median this short.
        intervals = sorted(self._intervals)
        n = len(intervals)
        median = 0.5 * (intervals[(n - 1) // 2] + intervals[n // 2])
        lo, hi = c.interval_band
        first = bisect.bisect_left(intervals, lo * median)
        end = bisect.bisect_right(intervals, hi * median)
        # Empty only when the two middle intervals straddle the band (a bimodal stream).
        period_ns = sum(intervals[first:end]) / (end - first) if end > first else median
        measured = snap_rate_hz(1e9 / period_ns, c.snap_fraction)
        self.measured_hz = measured
        settles = not self.settled and len(self._intervals) == c.window
        if settles or is_material_change(self.rate_hz, measured, c.change_fraction):
            self.changed = settles or measured != self.rate_hz
            self.rate_hz = measured
            self.guessed = False
        self.settled = self.settled or settles
