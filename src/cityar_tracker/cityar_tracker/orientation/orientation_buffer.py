"""The recent orientation samples of a node that needs the phone's attitude at an image's
stamp: the nearest sample, and how fast the phone turned around it.

Quaternions (w, x, y, z) rotate ``phone_imu`` into the filter's world frame; stamps are integer
nanoseconds. A late sample is put in its place; one older than every sample kept (a replay
restarted) starts the buffer over (:class:`~cityar_ros.time_buffer.StampedBuffer`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from cityar_ros.time_buffer import StampedBuffer


class OrientationBuffer:
    """The last ``maxlen`` orientation samples."""

    def __init__(self, maxlen: int = 400) -> None:
        self._samples: StampedBuffer[np.ndarray] = StampedBuffer(maxlen=maxlen)

    def __len__(self) -> int:
        return len(self._samples)

    def add(self, stamp_ns: int, q_world_from_imu_wxyz: np.ndarray) -> None:
        self._samples.add(stamp_ns, np.asarray(q_world_from_imu_wxyz, dtype=np.float64))

    def newest_stamp_ns(self) -> int:
        """The newest sample's stamp (call only when not empty)."""
        newest = self._samples.newest_stamp_ns()
        if newest is None:
            raise IndexError("no orientation sample yet")
        return newest

    def nearest(self, stamp_ns: int, max_gap_ns: int | None = None) -> Rotation | None:
        """The sample nearest to ``stamp_ns`` as world ← phone_imu; None when empty or when that
        sample is more than ``max_gap_ns`` away (then it tells nothing of the phone's attitude at
        the stamp: a phone turning at 90°/s is 90° further after 1 s)."""
        found = self._samples.nearest(stamp_ns, max_gap_ns)
        if found is None:
            return None
        return Rotation.from_quat(found[1], scalar_first=True)

    def turn_rate_rad_per_s(self, stamp_ns: int, half_window_ns: int = 50_000_000) -> float:
        """The rotation between the first and the last sample within ±``half_window_ns`` of
        ``stamp_ns`` over their time apart (rad/s); 0 with fewer than two samples there."""
        near = self._samples.within(stamp_ns, half_window_ns)
        if len(near) < 2 or near[-1][0] <= near[0][0]:
            return 0.0
        (t0, q0), (t1, q1) = near[0], near[-1]
        turn = Rotation.from_quat(q0, scalar_first=True).inv() * Rotation.from_quat(
            q1, scalar_first=True
        )
        return float(turn.magnitude()) / ((t1 - t0) / 1e9)
