"""OrientationBuffer: the nearest sample and the turn rate around a stamp."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cityar_tracker.orientation.orientation_buffer import OrientationBuffer


def _wxyz(yaw_rad: float) -> np.ndarray:
    x, y, z, w = Rotation.from_euler("z", yaw_rad).as_quat()
    return np.array([w, x, y, z])


def test_nearest_sample_and_turn_rate() -> None:
    buffer = OrientationBuffer(maxlen=100)
    assert buffer.nearest(0) is None and buffer.turn_rate_rad_per_s(0) == 0.0
    # Turning at 1.5 rad/s about the vertical for 0.5 s, then still, at 200 Hz.
    for k in range(200):
        t_s = k * 0.005
        buffer.add(int(t_s * 1e9), _wxyz(1.5 * min(t_s, 0.5)))
    assert len(buffer) == 100  # the oldest dropped
    nearest = buffer.nearest(int(0.9021e9))
    assert nearest.magnitude() == pytest.approx(0.75)
    assert buffer.turn_rate_rad_per_s(int(0.95e9)) == pytest.approx(0.0, abs=1e-9)
    turning = OrientationBuffer()
    for k in range(100):
        turning.add(k * 5_000_000, _wxyz(1.5 * k * 0.005))
    assert turning.turn_rate_rad_per_s(250_000_000) == pytest.approx(1.5, rel=1e-6)


def test_nearest_within_a_gap_only() -> None:
    """A stamp the samples do not reach (the stream lagging or silent) gets no orientation when
    a gap is given, rather than the last one, taken while the phone still turned."""
    buffer = OrientationBuffer()
    for k in range(100):  # 0.0-0.495 s at 200 Hz, turning at 1.5 rad/s
        buffer.add(k * 5_000_000, _wxyz(1.5 * k * 0.005))
    assert buffer.nearest(2_000_000_000) is not None  # no gap given: the last sample
    assert buffer.nearest(2_000_000_000, max_gap_ns=50_000_000) is None
    assert buffer.nearest(-60_000_000, max_gap_ns=50_000_000) is None  # before the first sample
    inside = buffer.nearest(250_000_000 + 2_000_000, max_gap_ns=50_000_000)
    assert inside is not None and inside.magnitude() == pytest.approx(0.375)
    assert buffer.nearest(495_000_000 + 49_000_000, max_gap_ns=50_000_000) is not None
