"""The fused pose's degraded state: none before any input, "no fix yet" while orientation comes
without an anchor, "no fix for N s" once the anchor is older than the limit, with the covariance
grown meanwhile; a new anchor ends it."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from cityar_ros.phone_frames import t_cam_from_imu
from cityar_tracker.fusion.fusion_session import NO_FIX_DEGRADED_S, FusionSession
from cityar_tracker.fusion.pose_fusion import PoseFusion

T0_NS = 1_700_000_000 * 10**9
SAMPLE_NS = 10_000_000
UPRIGHT_WXYZ = Rotation.from_euler("x", 90.0, degrees=True).as_quat(scalar_first=True)


def _feed(session: FusionSession, first: int, last: int) -> None:
    for k in range(first, last):
        stamp = T0_NS + k * SAMPLE_NS
        session.on_orientation(stamp, UPRIGHT_WXYZ, np.array([0.0, 0.0, 9.81]), stamp)


def test_degraded_without_a_fix_for_longer_than_the_limit() -> None:
    now = [T0_NS]
    session = FusionSession(
        PoseFusion(t_cam_from_imu("portrait")[:3, :3]),
        "map",
        "camera_optical",
        False,
        lambda: now[0],
    )
    assert session.degraded() == ""
    _feed(session, 0, 20)
    assert session.degraded().startswith("no fix yet")
    assert session.on_anchor(T0_NS + 10 * SAMPLE_NS, np.eye(3), np.zeros(3), np.eye(6) * 1e-4)
    _feed(session, 20, 40)
    assert session.degraded() == ""
    sigma_fresh = session.fusion.current().covariance[0, 0]
    steps = int(NO_FIX_DEGRADED_S * 1e9 / SAMPLE_NS) + 20
    _feed(session, 40, 40 + steps)
    assert session.degraded().startswith("no fix for ")
    assert session.fusion.current().covariance[0, 0] > 10 * sigma_fresh
    last = T0_NS + (40 + steps - 5) * SAMPLE_NS
    assert session.on_anchor(last, np.eye(3), np.zeros(3), np.eye(6) * 1e-4)
    _feed(session, 40 + steps, 40 + steps + 5)
    assert session.degraded() == ""
