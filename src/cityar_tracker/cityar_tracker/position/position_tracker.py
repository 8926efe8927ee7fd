"""What the position node publishes, and when: the estimator's positions with the latest
orientation, the room, and the last position repeated while no new one comes.

- A GNSS fix goes to the estimator with the satellite count last received, when that count is
  recent (the count's message has no stamp to pair by).
- An orientation sample (the orientation filter's output: orientation of ``phone_imu`` in ``map``
  and the accelerometer) becomes the orientation of every later output, and goes to the
  estimator for its steps. A sample with a negative first covariance entry carries no
  orientation (REP-145) and is ignored.
- Each estimate is published. Standing still indoors brings no steps, so while estimates stop the
  last one is repeated with the sample's stamp once per ``repeat_after_ns`` of data time.
- Before the first orientation the output's orientation is the identity with a variance that says
  unknown.

Positions in ``map`` (m), covariances m² (position) and rad² (rotation about the map axes),
quaternions w x y z, stamps ns; receive times s of any monotonic clock, given by the caller.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from cityar_tracker.position.position_estimator import GnssFix, PositionEstimate


class Estimator(Protocol):
    """What the tracker needs of ``PositionEstimator``."""

    def on_fix(self, fix: GnssFix) -> PositionEstimate | None: ...

    def on_imu(
        self, stamp_ns: int, accel_mps2: np.ndarray, quat_map_from_imu: np.ndarray
    ) -> PositionEstimate | None: ...


@dataclass(frozen=True)
class PositionTrackerConfig:
    """When a satellite count still counts, and how often a position is repeated."""

    # Receive time (s) a satellite count stays paired with the fixes that follow (its message
    # has no header to pair by): counts change slowly, so a wrong pairing shifts the
    # min_satellites gate by a second at most; an older count says nothing of the current fix.
    satellites_max_age_s: float = 2.0
    # Data time (ns) without a new estimate after which the last one goes out again with the
    # orientation sample's stamp: standing still indoors brings no steps, and subscribers still
    # get a position at 1 Hz.
    repeat_after_ns: int = 1_000_000_000
    # Orientation variance (rad² per axis) before the first orientation: π² says "any heading".
    unknown_orientation_var_rad2: float = math.pi**2


@dataclass(frozen=True)
class PublishedPosition:
    """One output: ``position_map_m`` (3,), ``quat_map_from_imu`` wxyz (4,), ``covariance``
    (6, 6) over position (m²) then rotation (rad²), ``room_id`` (the room's gml:id, "" in no
    room), ``source`` ('gnss' or 'pdr') and whether the user has just come into ``room_id``."""

    stamp_ns: int
    position_map_m: np.ndarray
    quat_map_from_imu: np.ndarray
    covariance: np.ndarray
    room_id: str
    source: str
    entered_room: bool


def fix_horizontal_std_m(position_covariance_m2: Sequence[float], known: bool) -> float:
    """The horizontal 1-sigma (m) of a NavSatFix's row-major 3×3 ENU covariance: the root of the
    mean of the east and north variances; NaN when the covariance is unknown or negative."""
    cov = position_covariance_m2
    if not known or cov[0] < 0:
        return math.nan
    return math.sqrt(0.5 * (cov[0] + cov[4]))


class PositionTracker:
    """Feed ``on_satellites``, ``on_fix`` and ``on_orientation`` as messages come; ``on_fix`` and
    ``on_orientation`` return what to publish, or None."""

    def __init__(self, estimator: Estimator, config: PositionTrackerConfig | None = None) -> None:
        self.config = config or PositionTrackerConfig()
        self._estimator = estimator
        self._quat: np.ndarray | None = None
        self._quat_cov_rad2: np.ndarray | None = None
        self._satellites: tuple[float, int] | None = None  # (received s, count)
        self._room: str | None = None
        self._last: PositionEstimate | None = None

    def on_satellites(self, count: int, received_s: float) -> None:
        """The number of satellites used in the fix, received at ``received_s``."""
        self._satellites = (received_s, count)

    def on_fix(self, fix: GnssFix, received_s: float) -> PublishedPosition | None:
        """A fix received at ``received_s``; its ``satellites`` are replaced by the recent count
        (None when there is none)."""
        sats = self._satellites
        recent = sats is not None and received_s - sats[0] < self.config.satellites_max_age_s
        est = self._estimator.on_fix(replace(fix, satellites=sats[1] if recent else None))
        return None if est is None else self._publish(est)

    def on_orientation(
        self,
        stamp_ns: int,
        accel_mps2: np.ndarray,
        quat_map_from_imu: np.ndarray,
        covariance_rad2: np.ndarray,
    ) -> PublishedPosition | None:
        """An orientation sample: accelerometer (m/s², ``phone_imu``), orientation (wxyz) and its
        3×3 covariance (rad²; [0, 0] < 0: no orientation)."""
        if covariance_rad2[0, 0] < 0:
            return None
        self._quat = np.asarray(quat_map_from_imu, np.float64)
        self._quat_cov_rad2 = np.asarray(covariance_rad2, np.float64)
        est = self._estimator.on_imu(stamp_ns, accel_mps2, self._quat)
        last = self._last
        if (
            est is None
            and last is not None
            and stamp_ns - last.stamp_ns > self.config.repeat_after_ns
        ):
            est = replace(last, stamp_ns=stamp_ns)
        return None if est is None else self._publish(est)

    def _publish(self, est: PositionEstimate) -> PublishedPosition:
        self._last = est
        cov = np.zeros((6, 6))
        cov[:3, :3] = est.covariance_m2
        if self._quat is None or self._quat_cov_rad2 is None:
            quat = np.array([1.0, 0.0, 0.0, 0.0])
            cov[3:, 3:] = np.eye(3) * self.config.unknown_orientation_var_rad2
        else:
            quat = self._quat
            cov[3:, 3:] = self._quat_cov_rad2
        entered = est.room_id is not None and est.room_id != self._room
        self._room = est.room_id
        return PublishedPosition(
            est.stamp_ns,
            np.asarray(est.position_map_m, np.float64),
            quat,
            cov,
            est.room_id or "",
            est.source,
            entered,
        )
