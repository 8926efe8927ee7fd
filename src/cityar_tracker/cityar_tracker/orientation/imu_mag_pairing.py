"""Which magnetometer reading goes with which IMU sample, and when a sample goes to the filter.

A reading pairs with the first IMU sample stamped strictly after it, which is the row it takes in
a `cityar orient` CSV (``hold_onto``), so the node and the command feed the filter the same pairs.
Of several readings before one sample only the newest is used (the filter's magnetometer step
runs once per sample). The streams arrive separately and a reading may come a moment after the
sample it belongs to, so IMU samples wait in a queue:

- until the first reading is in, at most ``first_mag_wait_ns`` of data time: the first heading
  comes from it (``OrientationFilter`` sets the initial heading from the first reading);
- with ``sync_mag``, every sample waits until the magnetometer stream has passed its stamp, at
  most ``sync_mag_wait_ns``: a replay then reproduces `cityar orient` exactly, at the cost of up
  to one magnetometer period of latency;
- when both streams pause (``stall_ns`` of receive time without input: the end of a replay, a
  stalled magnetometer), whatever waits goes to the filter.

Bad samples are the filter's to drop and count (``DropCounts``); this reports the counts with
the sample that changed them, so a caller can warn.

Stamps are integer ns; receive times are ns of any monotonic clock, given by the caller.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
from typing import Generic, Protocol, TypeVar

import numpy as np

from cityar_tracker.orientation.orientation_filter import DropCounts, OrientationEstimate

Payload = TypeVar("Payload")
"""What the caller keeps with a sample (the node: the message whose header and rates it echoes);
never looked at here."""


class OrientationUpdater(Protocol):
    """What the pairing needs of ``OrientationFilter``."""

    drops: DropCounts

    def update(
        self,
        stamp_ns: int,
        gyro_radps: np.ndarray,
        accel_mps2: np.ndarray,
        mag_t: np.ndarray | None = None,
    ) -> OrientationEstimate | None: ...


@dataclass(frozen=True)
class ImuMagPairingConfig:
    """How long IMU samples wait for the magnetometer."""

    # true: each sample waits for the magnetometer stream to pass its stamp (exact replays);
    # false: after the first reading, samples go to the filter as they come (no added latency).
    sync_mag: bool = False
    # Data time (ns) the first samples wait for the first reading before the filter starts
    # without: long enough for a magnetometer that starts late by a few of its periods, short
    # enough that a phone without one starts within a second.
    first_mag_wait_ns: int = 1_000_000_000
    # Data time (ns) a sample waits, with sync_mag, for the magnetometer stream to pass its
    # stamp: several periods of a 50 Hz magnetometer, so only a stalled one stops the wait.
    sync_mag_wait_ns: int = 100_000_000
    # Receive time (ns) without any input after which the streams count as paused and every
    # waiting sample is processed: the sync wait again, so a replay's tail is held no longer.
    stall_ns: int = 100_000_000
    # Readings kept for pairing: only the newest before a sample is used, so older ones may go;
    # 64 holds over 1 s of a 50 Hz magnetometer while the IMU stream is silent.
    pending_mag_depth: int = 64


@dataclass(frozen=True)
class FilteredSample(Generic[Payload]):
    """One IMU sample after the filter: the caller's payload, the estimate (None when the filter
    dropped the sample) and, when this sample changed the dropped or gap counts, a copy of the
    counts (None otherwise)."""

    payload: Payload
    estimate: OrientationEstimate | None
    drops_changed: DropCounts | None


@dataclass(frozen=True)
class _WaitingSample(Generic[Payload]):
    stamp_ns: int
    gyro_radps: np.ndarray
    accel_mps2: np.ndarray
    payload: Payload


class ImuMagPairing(Generic[Payload]):
    """Feeds ``orientation_filter`` (an ``OrientationFilter``) with IMU samples and the
    magnetometer readings that go with them. ``add_imu``, ``add_mag`` and ``flush_if_stalled`` return the samples processed by the
    call, in order."""

    def __init__(
        self, orientation_filter: OrientationUpdater, config: ImuMagPairingConfig | None = None
    ) -> None:
        self.config = config or ImuMagPairingConfig()
        self._filter = orientation_filter
        self._pending_mag: deque[tuple[int, np.ndarray]] = deque(
            maxlen=self.config.pending_mag_depth
        )
        self._waiting: deque[_WaitingSample[Payload]] = deque()
        self._started = False
        self._last_mag_ns = -1
        self._last_input_ns: int | None = None
        self._reported = (0, 0)  # (dropped, gap) last reported

    @property
    def waiting(self) -> int:
        """How many IMU samples wait for the magnetometer."""
        return len(self._waiting)

    def add_mag(
        self, stamp_ns: int, field_t: np.ndarray, received_ns: int
    ) -> list[FilteredSample[Payload]]:
        """A magnetometer reading (Tesla, ``phone_imu``) stamped ``stamp_ns``."""
        self._last_input_ns = received_ns
        self._pending_mag.append((stamp_ns, np.asarray(field_t, np.float64)))
        self._last_mag_ns = max(self._last_mag_ns, stamp_ns)
        return self._drain()

    def add_imu(
        self,
        stamp_ns: int,
        gyro_radps: np.ndarray,
        accel_mps2: np.ndarray,
        payload: Payload,
        received_ns: int,
    ) -> list[FilteredSample[Payload]]:
        """An IMU sample (rad/s, m/s², ``phone_imu``) stamped ``stamp_ns``."""
        self._last_input_ns = received_ns
        self._waiting.append(_WaitingSample(stamp_ns, gyro_radps, accel_mps2, payload))
        return self._drain()

    def flush_if_stalled(self, now_ns: int) -> list[FilteredSample[Payload]]:
        """Everything waiting, when no input came for more than ``stall_ns`` before ``now_ns``."""
        if (
            not self._waiting
            or self._last_input_ns is None
            or now_ns - self._last_input_ns <= self.config.stall_ns
        ):
            return []
        self._started = True
        return [self._process(self._waiting.popleft()) for _ in range(len(self._waiting))]

    def _drain(self) -> list[FilteredSample[Payload]]:
        done = []
        while self._waiting:
            if self._started and not self.config.sync_mag:
                done.append(self._process(self._waiting.popleft()))
                continue
            first_ns = self._waiting[0].stamp_ns
            waited_ns = self._waiting[-1].stamp_ns - first_ns
            limit_ns = (
                self.config.sync_mag_wait_ns if self._started else self.config.first_mag_wait_ns
            )
            if self._last_mag_ns < first_ns and waited_ns <= limit_ns:
                break
            self._started = True
            done.append(self._process(self._waiting.popleft()))
        return done

    def _process(self, sample: _WaitingSample[Payload]) -> FilteredSample[Payload]:
        # The newest reading stamped before the sample goes with it and the older ones go; one
        # stamped ahead of it waits for its own sample. Readings are searched, not taken from
        # the front only: one stamped far ahead (a bad clock, a replay starting over) must not
        # hold back every reading that arrives behind it.
        mag = None
        if self._pending_mag:
            before = [r for r in self._pending_mag if r[0] < sample.stamp_ns]
            if before:
                mag = max(before, key=lambda r: r[0])[1]
                ahead = [r for r in self._pending_mag if r[0] >= sample.stamp_ns]
                self._pending_mag = deque(ahead, maxlen=self.config.pending_mag_depth)
        estimate = self._filter.update(sample.stamp_ns, sample.gyro_radps, sample.accel_mps2, mag)
        drops = self._filter.drops
        changed = None
        if (drops.dropped, drops.gap) != self._reported:
            self._reported = (drops.dropped, drops.gap)
            changed = replace(drops)
        return FilteredSample(sample.payload, estimate, changed)
