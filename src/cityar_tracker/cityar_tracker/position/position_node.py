"""Position node: `/phone/fix` (+ `/phone/fix/satellites`) and `/cityar/imu/data` → `/cityar/position`.

PoseWithCovarianceStamped in ``fixed_frame`` (``map``): the coarse position (GNSS outdoors, PDR
indoors) with its covariance, and the orientation filter's latest orientation with its
covariance in the rotation block. The algorithm is ``position_estimator.PositionEstimator`` on
the city DB (``db``; ``store_estimator``: origin and CRS, terrain height, building footprints,
wall segments with the doors cut out, and the room at a point; the footprints and walls read by
area around the user, never the city's at start); what goes out when is
``position_tracker.PositionTracker``. With every position it publishes the room the user is in on
`/cityar/position/room` (std_msgs/String, the room's gml:id; empty when in no room). This shell
only converts messages and parameters.

Parameters: ``db`` (path; without it ``crs`` and ``origin`` [x, y, z] in the CRS give the frame,
no buildings, and the height is the fixes' ellipsoidal height in the model's heights, EPSG
``vertical_srid``, 0 not stated: through the geoid), ``body_height`` (m), ``min_satellites``, ``skip_first_fixes``,
``average_fixes``, ``gnss_timeout`` (s), ``fixed_frame``, ``seed`` (particle filter),
``plan_radius``, ``plan_margin`` (m: the buildings within their sum of the user are read, again
once the user has moved ``plan_margin``; ``store_estimator``).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, NavSatFix, NavSatStatus
from std_msgs.msg import Header, String, UInt8

from cityar_ros import topics
from cityar_ros.adaptive_subscription import AdaptiveSubscription
from cityar_ros.diagnostics_publisher import DiagnosticsPublisher
from cityar_ros.input_validation import (
    DropReason,
    InputGuard,
    covariance_problem,
    finite_problem,
    fix_problem,
    quaternion_problem,
)
from cityar_ros.ros_conversions import ns_to_stamp, quat_msg_to_wxyz, stamp_to_ns
from cityar_tracker.errors import TrackerError
from cityar_tracker.position.position_estimator import (
    GnssFix,
    PositionConfig,
    PositionEstimator,
    gnss_heights,
)
from cityar_tracker.position.position_tracker import (
    PositionTracker,
    PublishedPosition,
    fix_horizontal_std_m,
)
from cityar_tracker.position.store_estimator import (
    PLAN_MARGIN_M,
    PLAN_RADIUS_M,
    FloorPlan,
    PositionEstimatorByArea,
)

FIX_IN = topics.FIX
SATELLITES_IN = topics.FIX_SATELLITES
IMU_IN = topics.ORIENTATION
POSITION_OUT = topics.POSITION
ROOM_OUT = topics.POSITION_ROOM


class PositionNode:
    """Turns NavSatFix / UInt8 / Imu messages into tracker calls and publishes what comes out.
    Inputs go through the validation layer (``input_validation``) first; when their time jumps
    back (a looped bag) the tracker starts over from ``new_tracker``."""

    def __init__(
        self, node: Node, new_tracker: Callable[[], PositionTracker], fixed_frame: str
    ) -> None:
        self._log = node.get_logger()
        self._new_tracker = new_tracker
        self._tracker = new_tracker()
        self._fixed_frame = fixed_frame
        self.guard = InputGuard()
        DiagnosticsPublisher(node, self.guard)
        reliable = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        self._pub = node.create_publisher(PoseWithCovarianceStamped, POSITION_OUT, reliable)
        self._room_pub = node.create_publisher(String, ROOM_OUT, reliable)
        # GNSS drivers and phone apps publish best-effort or reliable: take either.
        self._inputs = (
            AdaptiveSubscription(node, NavSatFix, FIX_IN, self.on_fix, depth=200),
            AdaptiveSubscription(node, UInt8, SATELLITES_IN, self.on_satellites, depth=200),
        )
        node.create_subscription(Imu, IMU_IN, self.on_imu, reliable)

    def _accept(self, stream: str, header: Header, problem: DropReason | None) -> bool:
        problem = problem or self.guard.frames.problem(stream, header.frame_id)
        if not self.guard.accept(stream, problem, stamp_to_ns(header.stamp)):
            return False
        if self.guard.take_restart():
            self._tracker = self._new_tracker()
            self._log.warning(f"{stream}: time jumped back; position tracking restarted")
        return True

    def on_fix(self, msg: NavSatFix) -> None:
        if not self._accept(FIX_IN, msg.header, fix_problem(msg.latitude, msg.longitude)):
            return
        known = msg.position_covariance_type != NavSatFix.COVARIANCE_TYPE_UNKNOWN
        fix = GnssFix(
            stamp_to_ns(msg.header.stamp),
            msg.latitude,
            msg.longitude,
            msg.altitude,
            fix_horizontal_std_m(msg.position_covariance, known),
            None,
            msg.status.status >= NavSatStatus.STATUS_FIX,
        )
        self._publish(self._tracker.on_fix(fix, time.monotonic()))

    def on_satellites(self, msg: UInt8) -> None:
        self._tracker.on_satellites(int(msg.data), time.monotonic())

    def on_imu(self, msg: Imu) -> None:
        a = msg.linear_acceleration
        o = msg.orientation
        problem = (
            quaternion_problem([o.x, o.y, o.z, o.w])
            or finite_problem([a.x, a.y, a.z])
            or covariance_problem(msg.orientation_covariance, 3)
        )
        if not self._accept(IMU_IN, msg.header, problem):
            return
        self._publish(
            self._tracker.on_orientation(
                stamp_to_ns(msg.header.stamp),
                np.array([a.x, a.y, a.z]),
                quat_msg_to_wxyz(msg.orientation),
                np.asarray(msg.orientation_covariance, np.float64).reshape(3, 3),
            )
        )

    def _publish(self, position: PublishedPosition | None) -> None:
        if position is None:
            return
        out = PoseWithCovarianceStamped()
        out.header.stamp = ns_to_stamp(position.stamp_ns)
        out.header.frame_id = self._fixed_frame
        pos = out.pose.pose.position
        pos.x, pos.y, pos.z = (float(v) for v in position.position_map_m)
        o = out.pose.pose.orientation
        o.w, o.x, o.y, o.z = (float(v) for v in position.quat_map_from_imu)
        out.pose.covariance = position.covariance.ravel().tolist()
        self._pub.publish(out)
        self._room_pub.publish(String(data=position.room_id))
        if position.entered_room:
            self._log.info(f"in room {position.room_id} ({position.source})")


def main(argv: list[str] | None = None) -> int:
    from cityar_ros.ros_env import exit_at_start, spin_until_shutdown, start_node

    node = start_node("position", argv)
    log = node.get_logger()
    p = node.declare_parameter
    fixed_frame = p("fixed_frame", "map").value
    config = PositionConfig(
        min_satellites=p("min_satellites", 4).value,
        skip_first_fixes=p("skip_first_fixes", 10).value,
        average_fixes=p("average_fixes", 10).value,
        gnss_timeout_s=p("gnss_timeout", 3.0).value,
        body_height_m=p("body_height", 1.6).value,
    )
    rng = np.random.default_rng(p("seed", 0).value)
    db = p("db", "").value
    plan_radius_m = float(p("plan_radius", PLAN_RADIUS_M).value)
    plan_margin_m = float(p("plan_margin", PLAN_MARGIN_M).value)
    store = None
    try:
        if db:
            from cityar_store.city_store import open_store
            from cityar_store.errors import StoreError

            def log_plan(plan: FloorPlan) -> None:
                x_m, y_m = plan.centre_map_m
                log.info(
                    f"{len(plan.footprints)} buildings, {len(plan.walls_xy_m)} wall segments, "
                    f"{plan.n_doors} doors within {plan.reach_m:.0f} m of ({x_m:.0f}, {y_m:.0f})"
                )

            try:
                store = open_store(db, body_height_m=config.body_height_m)
                estimator = PositionEstimatorByArea(
                    store, config, rng, plan_radius_m, plan_margin_m, log_plan
                )
            except StoreError as err:
                raise TrackerError(str(err)) from None
            log.info(
                f"{db}: buildings, walls and doors read within {plan_radius_m + plan_margin_m} m"
                f" of the user, again after {plan_margin_m} m"
            )
            opened = store

            def new_estimator() -> PositionEstimator:
                return PositionEstimatorByArea(
                    opened, config, rng, plan_radius_m, plan_margin_m, log_plan
                )
        else:
            crs = p("crs", "").value
            origin = list(p("origin", [0.0, 0.0, 0.0]).value)
            if not crs or len(origin) != 3:
                raise TrackerError("set db (the city DB), or crs and origin [x, y, z]")
            heights = gnss_heights(p("vertical_srid", 0).value)
            log.info(f"no terrain: heights from GNSS, {heights.description}")

            def new_estimator() -> PositionEstimator:
                return PositionEstimator(
                    crs, origin, None, [], np.zeros((0, 2, 2)), None, config, rng, heights=heights
                )

            estimator = new_estimator()
    except TrackerError as err:
        return exit_at_start(node, f"position: {err}")
    # The first tracker takes the estimator built (and checked) above; a restart builds anew.
    first = [estimator]

    def new_tracker() -> PositionTracker:
        return PositionTracker(first.pop() if first else new_estimator())

    PositionNode(node, new_tracker, fixed_frame)
    try:
        spin_until_shutdown(node)
    finally:
        if store is not None:
            store.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
