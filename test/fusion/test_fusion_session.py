"""The fusion node's ROS-free behaviour: a pose per orientation sample the node keeps up with,
the newest by the timer once behind, invalid samples ignored, zero accelerometer readings taken
as not measured, anchors dropped when older than the orientation, the TF only when asked."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cityar_ros.phone_frames import t_cam_from_imu
from cityar_tracker.fusion.fusion_session import MAX_BACKLOG_NS, FusionSession, Publication
from cityar_tracker.fusion.pose_fusion import PoseFusion

R_CAM_FROM_IMU = t_cam_from_imu("portrait")[:3, :3]
T0_NS = 1_700_000_000 * 10**9
SAMPLE_NS = 5_000_000
AT_REST_M_S2 = np.array([0.0, 0.0, 9.81])
UPRIGHT_WXYZ = Rotation.from_euler("x", 90.0, degrees=True).as_quat(scalar_first=True)


class _Clock:
    """The time the session reads (ns), set by the test."""

    def __init__(self, now_ns: int) -> None:
        self.now_ns = now_ns

    def __call__(self) -> int:
        return self.now_ns


class _RecordingFusion(PoseFusion):
    """A PoseFusion that keeps what it was given."""

    def __init__(self) -> None:
        super().__init__(R_CAM_FROM_IMU)
        self.orientations: list[tuple[int, np.ndarray | None]] = []
        self.anchors: list[tuple[int, bool]] = []

    def add_orientation(self, stamp_ns, q_world_from_imu_wxyz, specific_force_imu_m_s2=None):
        self.orientations.append((stamp_ns, specific_force_imu_m_s2))
        super().add_orientation(stamp_ns, q_world_from_imu_wxyz, specific_force_imu_m_s2)

    def add_anchor(self, stamp_ns, r_map_from_cam, p_map_cam_m, covariance, tracked=False):
        self.anchors.append((stamp_ns, tracked))
        return super().add_anchor(stamp_ns, r_map_from_cam, p_map_cam_m, covariance, tracked)


def _session(publish_tf: bool = True) -> tuple[FusionSession, _RecordingFusion, _Clock]:
    clock = _Clock(T0_NS)
    fusion = _RecordingFusion()
    return FusionSession(fusion, "map", "camera_optical", publish_tf, clock_ns=clock), fusion, clock


def _sample(session: FusionSession, clock: _Clock, stamp_ns: int, late_ns: int = 0):
    """An upright phone's sample that arrived at its stamp, taken in ``late_ns`` after."""
    clock.now_ns = stamp_ns + late_ns
    return session.on_orientation(stamp_ns, UPRIGHT_WXYZ, AT_REST_M_S2, received_ns=stamp_ns)


def _anchored(publish_tf: bool = True) -> tuple[FusionSession, _RecordingFusion, _Clock]:
    """A session with samples from T0 on for 0.1 s and a door fix in them."""
    session, fusion, clock = _session(publish_tf)
    for k in range(20):
        _sample(session, clock, T0_NS + k * SAMPLE_NS)
    assert session.on_anchor(
        T0_NS + 10 * SAMPLE_NS, np.eye(3), np.array([1.0, 2.0, 1.5]), np.eye(6) * 1e-4
    )
    return session, fusion, clock


def test_no_pose_goes_out_before_an_anchor() -> None:
    session, fusion, clock = _session()
    assert _sample(session, clock, T0_NS) is None
    assert session.on_timer() is None
    assert len(fusion.orientations) == 1


def test_a_sample_the_node_keeps_up_with_gives_its_pose() -> None:
    session, _, clock = _anchored()
    stamp = T0_NS + 20 * SAMPLE_NS
    out = _sample(session, clock, stamp, late_ns=MAX_BACKLOG_NS)
    assert isinstance(out, Publication)
    assert out.pose.stamp_ns == stamp
    assert (out.frame_id, out.tf_child_frame_id) == ("map", "camera_optical")
    np.testing.assert_allclose(out.pose.p_map_cam_m, [1.0, 2.0, 1.5])
    assert session.on_timer() is None


def test_samples_taken_in_while_behind_go_out_as_the_newest_by_the_timer() -> None:
    session, fusion, clock = _anchored()
    stamps = [T0_NS + (20 + k) * SAMPLE_NS for k in range(5)]
    for stamp in stamps:
        assert _sample(session, clock, stamp, late_ns=MAX_BACKLOG_NS + 1) is None
    # Every one of them went into the fusion; the timer sends the newest, once.
    assert [s for s, _ in fusion.orientations[-5:]] == stamps
    out = session.on_timer()
    assert out is not None and out.pose.stamp_ns == stamps[-1]
    assert session.on_timer() is None


def test_a_sample_caught_up_with_goes_out_and_leaves_the_timer_nothing() -> None:
    session, _, clock = _anchored()
    behind = T0_NS + 20 * SAMPLE_NS
    assert _sample(session, clock, behind, late_ns=MAX_BACKLOG_NS + 1) is None
    out = _sample(session, clock, behind + SAMPLE_NS)
    assert out is not None and out.pose.stamp_ns == behind + SAMPLE_NS
    assert session.on_timer() is None


def test_a_sample_without_a_reception_time_counts_as_kept_up_with() -> None:
    session, _, clock = _anchored()
    stamp = T0_NS + 20 * SAMPLE_NS
    clock.now_ns = stamp + 10 * MAX_BACKLOG_NS
    out = session.on_orientation(stamp, UPRIGHT_WXYZ, AT_REST_M_S2, received_ns=0)
    assert out is not None and out.pose.stamp_ns == stamp


def test_a_quaternion_that_is_no_attitude_is_ignored() -> None:
    session, fusion, clock = _anchored()
    taken = len(fusion.orientations)
    for q in (np.array([np.nan, 0.0, 0.0, 0.0]), 1.01 * UPRIGHT_WXYZ, np.zeros(4)):
        stamp = T0_NS + 30 * SAMPLE_NS
        clock.now_ns = stamp
        assert session.on_orientation(stamp, q, AT_REST_M_S2, received_ns=stamp) is None
    assert len(fusion.orientations) == taken
    assert session.on_timer() is None


def test_an_all_zero_or_non_finite_accelerometer_reading_goes_in_as_not_measured() -> None:
    session, fusion, clock = _session()
    readings = (np.zeros(3), np.array([0.0, np.inf, 9.81]), AT_REST_M_S2)
    for k, force in enumerate(readings):
        stamp = T0_NS + k * SAMPLE_NS
        clock.now_ns = stamp
        session.on_orientation(stamp, UPRIGHT_WXYZ, force, received_ns=stamp)
    given = [force for _, force in fusion.orientations]
    assert given[0] is None and given[1] is None
    np.testing.assert_array_equal(given[2], AT_REST_M_S2)


def test_an_anchor_before_any_orientation_or_older_than_it_is_dropped() -> None:
    session, fusion, clock = _session()
    assert not session.on_anchor(T0_NS, np.eye(3), np.zeros(3), np.eye(6))
    _sample(session, clock, T0_NS)
    assert not session.on_anchor(T0_NS - 1, np.eye(3), np.zeros(3), np.eye(6))
    assert fusion.anchors_rejected == 2 and not fusion.has_anchor


def test_an_anchor_ahead_of_the_orientation_waits_for_it() -> None:
    session, fusion, clock = _session()
    _sample(session, clock, T0_NS)
    assert session.on_anchor(T0_NS + 2 * SAMPLE_NS, np.eye(3), np.zeros(3), np.eye(6) * 1e-4)
    assert _sample(session, clock, T0_NS + SAMPLE_NS) is None
    out = _sample(session, clock, T0_NS + 2 * SAMPLE_NS)
    assert out is not None and fusion.has_anchor


def test_a_tracked_pose_goes_into_the_fusion_as_tracked() -> None:
    session, fusion, _ = _anchored()
    assert session.on_anchor(
        T0_NS + 15 * SAMPLE_NS, np.eye(3), np.zeros(3), np.eye(6) * 1e-4, tracked=True
    )
    assert fusion.anchors[-2:] == [(T0_NS + 10 * SAMPLE_NS, False), (T0_NS + 15 * SAMPLE_NS, True)]


def test_a_coarse_position_moves_a_pose_without_a_velocity() -> None:
    session, _, clock = _session()
    session.on_position(T0_NS, np.array([10.0, 10.0, 1.6]))
    _sample(session, clock, T0_NS)
    assert session.on_anchor(T0_NS, np.eye(3), np.array([10.2, 9.9, 1.5]), np.eye(6) * 1e-4)
    session.on_position(T0_NS + SAMPLE_NS, np.array([11.0, 10.5, 1.6]))
    out = _sample(session, clock, T0_NS + SAMPLE_NS)
    assert out is not None
    np.testing.assert_allclose(out.pose.p_map_cam_m, [11.2, 10.4, 1.5])


def test_the_tf_goes_out_only_when_asked() -> None:
    session, _, clock = _anchored(publish_tf=False)
    out = _sample(session, clock, T0_NS + 20 * SAMPLE_NS)
    assert out is not None and out.tf_child_frame_id is None and out.frame_id == "map"


@pytest.mark.parametrize(
    ("rotation", "position", "covariance", "why"),
    [
        (np.full((3, 3), np.nan), np.zeros(3), np.eye(6), "not finite"),
        (np.eye(3), np.array([np.inf, 0.0, 0.0]), np.eye(6), "not finite"),
        (2.0 * np.eye(3), np.zeros(3), np.eye(6), "no rotation"),
        (np.diag([1.0, 1.0, -1.0]), np.zeros(3), np.eye(6), "no rotation"),
        (np.eye(3), np.zeros(3), np.full((6, 6), np.nan), "no covariance"),
        (np.eye(3), np.zeros(3), -np.eye(6), "no covariance"),
    ],
)
def test_an_anchor_that_is_no_pose_is_dropped_and_the_fusion_goes_on(
    rotation, position, covariance, why
) -> None:
    session, fusion, clock = _session()
    for k in range(20):
        _sample(session, clock, T0_NS + k * SAMPLE_NS)
    assert not session.on_anchor(T0_NS + 10 * SAMPLE_NS, rotation, position, covariance)
    assert why in session.last_drop and not fusion.anchors
    assert session.on_anchor(
        T0_NS + 12 * SAMPLE_NS, np.eye(3), np.array([1.0, 2.0, 1.5]), np.eye(6) * 1e-4
    )
    assert session.last_drop == ""
    out = _sample(session, clock, T0_NS + 20 * SAMPLE_NS)
    assert out is not None and np.all(np.isfinite(out.pose.p_map_cam_m))
