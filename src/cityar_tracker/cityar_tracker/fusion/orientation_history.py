"""The orientation filter's recent samples as the fusion needs them: the attitude at an anchor
image's stamp (interpolated), how fast the phone turned around it, how far it turned about the
vertical, and the accelerometer's readings to integrate between anchors.

Quaternions (w, x, y, z) rotate ``phone_imu`` into the filter's ``world`` (z up); stamps are
integer nanoseconds, strictly increasing (a late or repeated sample is not taken).
"""

from __future__ import annotations

import bisect
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from cityar_tracker.fusion.angles import world_z_turn


@dataclass(frozen=True)
class SampleSpan:
    """The samples in (``stamps_ns[0]``, ``stamps_ns[-1]``]: ``stamps_ns`` (n + 1) the span's
    start then each sample's stamp; ``forces_world_m_s2`` (n × 3) each sample's specific force in
    world (NaN where not measured); ``q_world_from_imu_wxyz`` ((n + 1) × 4) the attitude of the
    last sample at or before the start, then each sample's."""

    stamps_ns: np.ndarray
    forces_world_m_s2: np.ndarray
    q_world_from_imu_wxyz: np.ndarray


class OrientationHistory:
    """The samples of the last ``buffer_s`` seconds (before the newest): attitude, specific force
    turned into world, and the turn about world's z accumulated from sample to sample (rad,
    unwrapped; its origin is arbitrary, only differences count)."""

    def __init__(self, buffer_s: float) -> None:
        self._buffer_ns = int(buffer_s * 1e9)
        self._stamps: deque[int] = deque()
        self._quats_wxyz: deque[np.ndarray] = deque()
        self._forces_world: deque[np.ndarray] = deque()
        self._turned_rad: deque[float] = deque()

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def first_ns(self) -> int:
        """The oldest sample's stamp (call only when not empty)."""
        return self._stamps[0]

    @property
    def last_ns(self) -> int:
        """The newest sample's stamp (call only when not empty)."""
        return self._stamps[-1]

    @property
    def last_turned_rad(self) -> float:
        """The accumulated turn at the newest sample (rad; call only when not empty)."""
        return self._turned_rad[-1]

    def last_world_from_imu(self) -> Rotation:
        """The newest sample's attitude, world ← phone_imu (call only when not empty)."""
        return Rotation.from_quat(self._quats_wxyz[-1], scalar_first=True)

    def add(
        self,
        stamp_ns: int,
        q_world_from_imu_wxyz: np.ndarray,
        specific_force_imu_m_s2: np.ndarray | None = None,
    ) -> bool:
        """Take a sample (the accelerometer's reading in phone_imu, m/s², when there is one) and
        forget those older than the buffer; False, and nothing taken, when ``stamp_ns`` is not
        newer than the newest sample's."""
        if self._stamps and stamp_ns <= self._stamps[-1]:
            return False
        q = np.asarray(q_world_from_imu_wxyz, dtype=np.float64)
        self._turned_rad.append(
            self._turned_rad[-1] + world_z_turn(self._quats_wxyz[-1], q)
            if self._quats_wxyz
            else 0.0
        )
        self._stamps.append(stamp_ns)
        self._quats_wxyz.append(q)
        self._forces_world.append(
            np.full(3, np.nan)
            if specific_force_imu_m_s2 is None
            else Rotation.from_quat(q, scalar_first=True).apply(
                np.asarray(specific_force_imu_m_s2, float)
            )
        )
        horizon = stamp_ns - self._buffer_ns
        while self._stamps and self._stamps[0] < horizon:
            self._stamps.popleft()
            self._quats_wxyz.popleft()
            self._forces_world.popleft()
            self._turned_rad.popleft()
        return True

    def world_from_imu_at(self, stamp_ns: int) -> Rotation | None:
        """The attitude at ``stamp_ns`` (slerp between the samples around it); None outside the
        buffer."""
        if not self._stamps or stamp_ns < self._stamps[0] or stamp_ns > self._stamps[-1]:
            return None
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if self._stamps[i] == stamp_ns:
            return Rotation.from_quat(self._quats_wxyz[i], scalar_first=True)
        t0, t1 = self._stamps[i - 1], self._stamps[i]
        slerp = Slerp(
            [0.0, 1.0],
            Rotation.from_quat([self._quats_wxyz[i - 1], self._quats_wxyz[i]], scalar_first=True),
        )
        return slerp([(stamp_ns - t0) / (t1 - t0)])[0]

    def turned_at(self, stamp_ns: int) -> float:
        """The accumulated turn about world's z at ``stamp_ns`` (rad), interpolated;
        ``stamp_ns`` within the buffer."""
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if self._stamps[i] == stamp_ns:
            return self._turned_rad[i]
        t0, t1 = self._stamps[i - 1], self._stamps[i]
        w = (stamp_ns - t0) / (t1 - t0)
        return (1.0 - w) * self._turned_rad[i - 1] + w * self._turned_rad[i]

    def turn_rate_at(self, stamp_ns: int, window_s: float) -> float:
        """The phone's rotation rate (rad/s) around ``stamp_ns``, over ±``window_s`` clipped to
        the buffer; ``stamp_ns`` within the buffer."""
        half = int(window_s * 1e9)
        before = self.world_from_imu_at(max(stamp_ns - half, self._stamps[0]))
        after = self.world_from_imu_at(min(stamp_ns + half, self._stamps[-1]))
        span_s = (
            min(stamp_ns + half, self._stamps[-1]) - max(stamp_ns - half, self._stamps[0])
        ) / 1e9
        if before is None or after is None or span_s <= 0:
            return 0.0
        return float((before.inv() * after).magnitude()) / span_s

    def span(self, start_ns: int, end_ns: int) -> SampleSpan | None:
        """The samples in (``start_ns``, ``end_ns``]; None when there is none, or none at or
        before ``start_ns`` to start from."""
        lo = bisect.bisect_right(self._stamps, start_ns)
        hi = bisect.bisect_right(self._stamps, end_ns)
        if lo == 0 or hi <= lo:
            return None
        return SampleSpan(
            stamps_ns=np.array([start_ns] + [self._stamps[i] for i in range(lo, hi)], np.int64),
            forces_world_m_s2=np.array([self._forces_world[i] for i in range(lo, hi)]),
            q_world_from_imu_wxyz=np.array([self._quats_wxyz[i] for i in range(lo - 1, hi)]),
        )
