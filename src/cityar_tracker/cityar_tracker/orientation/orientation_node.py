"""Orientation node: `/phone/imu/data_raw` (+ `/phone/imu/mag`) → `/cityar/imu/data`.

The output Imu carries the orientation of ``phone_imu`` in ``fixed_frame`` (``map``), its
covariance (rad², about the map axes), and the input's rates and accelerations unchanged, like
imu_tools' filters. The algorithm is ``orientation_filter.OrientationFilter``, fed by
``imu_mag_pairing.ImuMagPairing`` (which magnetometer reading goes with which IMU sample); the
place comes from ``place``. This shell only converts messages and parameters.

Parameters (imu_tools names where the job is the same): ``use_mag`` (true: 9D absolute; false:
6D relative, the magnetometer then only sets the initial heading), ``world_frame`` (``enu``
only), ``declination`` and ``meridian_convergence`` (rad; NaN: from the WMM / pyproj at the
place), the place as ``db`` (the city DB: its origin and CRS) or ``latitude``/``longitude``
(deg) with ``crs``, ``date`` (YYYY-MM-DD, empty: today), ``rate`` and ``mag_rate`` (Hz; 0, the
default: estimated from the stamps, logged once settled and on every change; a positive rate is
fixed, and a warning says when the stamps contradict it), ``tau_acc``/``tau_mag`` (s, VQF's time
constants), ``smoothing_tau`` (s, EWMA of eq 2.27, 0 off),
``publish_tf`` and ``fixed_frame``, ``sync_mag`` (false; true: each IMU sample waits for the
magnetometer stream to pass its stamp, so a replay reproduces `cityar orient` exactly).
"""

from __future__ import annotations

import datetime as dt
import math
import sys
import time
from collections.abc import Callable

import numpy as np
from geometry_msgs.msg import TransformStamped, Vector3
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, MagneticField
from tf2_msgs.msg import TFMessage

from cityar_ros import topics
from cityar_ros.adaptive_subscription import AdaptiveSubscription
from cityar_ros.diagnostics_publisher import DiagnosticsPublisher
from cityar_ros.input_validation import DropReason, InputGuard, finite_problem
from cityar_ros.ros_conversions import stamp_to_ns
from cityar_ros.wall_timer import create_wall_timer
from cityar_tracker.errors import TrackerError
from cityar_tracker.orientation.imu_mag_pairing import (
    FilteredSample,
    ImuMagPairing,
    ImuMagPairingConfig,
)
from cityar_tracker.orientation.orientation_filter import (
    INITIAL_MAG_RATE_HZ,
    INITIAL_RATE_HZ,
    OrientationFilter,
    OrientationFilterConfig,
)
from cityar_tracker.orientation.place import heading_from_parameters, place_from_parameters

IMU_IN = topics.IMU_RAW
MAG_IN = topics.MAG
IMU_OUT = topics.ORIENTATION
# How often (s, wall clock) the node looks for streams that paused with samples still waiting:
# half the pairing's stall time, so a replay's last samples come out within ~0.15 s.
STALL_CHECK_PERIOD_S = 0.05


def _vector(v: Vector3) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


def _rate(fixed_hz: float | None, initial_hz: float) -> str:
    return f"{fixed_hz:.0f} Hz" if fixed_hz else f"the stamps' rate (from {initial_hz:.0f} Hz)"


# A fresh pairing over a fresh filter: at the start and after the inputs' time jumped back.
FilterFactory = Callable[[], tuple[ImuMagPairing[Imu], OrientationFilter]]


class OrientationNode:
    """Turns Imu / MagneticField messages into pairing calls and publishes what comes out.
    Inputs go through the validation layer (``input_validation``) first; when their time jumps
    back (a looped bag) the filter starts over from ``new_filter``."""

    def __init__(
        self, node: Node, new_filter: FilterFactory, fixed_frame: str, publish_tf: bool
    ) -> None:
        self._log = node.get_logger()
        self._new_filter = new_filter
        self._pairing, self._filter = new_filter()
        self._fixed_frame = fixed_frame
        self.guard = InputGuard()
        DiagnosticsPublisher(node, self.guard)
        reliable = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        self._imu_pub = node.create_publisher(Imu, IMU_OUT, reliable)
        self._tf_pub = node.create_publisher(TFMessage, topics.TF, 100) if publish_tf else None
        create_wall_timer(node, STALL_CHECK_PERIOD_S, self.flush_stalled)
        # Phone apps and drivers publish best-effort or reliable: take either.
        self._inputs = (
            AdaptiveSubscription(node, Imu, IMU_IN, self.on_imu, depth=200),
            AdaptiveSubscription(node, MagneticField, MAG_IN, self.on_mag, depth=200),
        )

    def on_imu(self, msg: Imu) -> None:
        stamp_ns = stamp_to_ns(msg.header.stamp)
        gyro, accel = _vector(msg.angular_velocity), _vector(msg.linear_acceleration)
        if not self._accept(IMU_IN, msg, finite_problem(gyro, accel), stamp_ns):
            return
        self._publish(self._pairing.add_imu(stamp_ns, gyro, accel, msg, time.monotonic_ns()))

    def on_mag(self, msg: MagneticField) -> None:
        stamp_ns = stamp_to_ns(msg.header.stamp)
        field_t = _vector(msg.magnetic_field)
        if not self._accept(MAG_IN, msg, finite_problem(field_t), stamp_ns):
            return
        self._publish(self._pairing.add_mag(stamp_ns, field_t, time.monotonic_ns()))

    def _accept(
        self, stream: str, msg: Imu | MagneticField, problem: DropReason | None, stamp_ns: int
    ) -> bool:
        problem = problem or self.guard.frames.problem(stream, msg.header.frame_id)
        if not self.guard.accept(stream, problem, stamp_ns):
            return False
        if self.guard.take_restart():
            # What waits belongs to the old time line; the filter starts over as at start-up.
            self._pairing, self._filter = self._new_filter()
            self._log.warning(f"{stream}: time jumped back; orientation filter restarted")
        return True

    def flush_stalled(self) -> None:
        self._publish(self._pairing.flush_if_stalled(time.monotonic_ns()))

    def _publish(self, samples: list[FilteredSample[Imu]]) -> None:
        rates = self._filter.take_rates_report()
        if rates is not None:
            log = self._log.warning if rates.mismatch else self._log.info
            log(f"sample rates: {rates.describe()}")
        for sample in samples:
            drops = sample.drops_changed
            if drops is not None:
                self._log.warning(
                    f"IMU input: {drops.dropped} dropped (non-finite {drops.non_finite}, "
                    f"zero-norm {drops.zero_norm}, duplicate {drops.duplicate}, out-of-order "
                    f"{drops.out_of_order}), {drops.gap} gaps, {drops.restart} restarts",
                    throttle_duration_sec=5.0,
                )
            est = sample.estimate
            if est is None:
                continue
            msg = sample.payload
            qw, qx, qy, qz = (float(v) for v in est.quat_map_from_imu)
            out = Imu()
            out.header = msg.header
            o = out.orientation
            o.x, o.y, o.z, o.w = qx, qy, qz, qw
            out.orientation_covariance = est.covariance_rad2.ravel().tolist()
            out.angular_velocity = msg.angular_velocity
            out.angular_velocity_covariance = msg.angular_velocity_covariance
            out.linear_acceleration = msg.linear_acceleration
            out.linear_acceleration_covariance = msg.linear_acceleration_covariance
            self._imu_pub.publish(out)
            if self._tf_pub is not None:
                tf = TransformStamped()
                tf.header.stamp = msg.header.stamp
                tf.header.frame_id = self._fixed_frame
                tf.child_frame_id = msg.header.frame_id or "phone_imu"
                tf.transform.rotation = out.orientation
                self._tf_pub.publish(TFMessage(transforms=[tf]))


def main(argv: list[str] | None = None) -> int:
    from cityar_ros.ros_env import exit_at_start, spin_until_shutdown, start_node

    node = start_node("orientation", argv)
    log = node.get_logger()
    p = node.declare_parameter
    use_mag = p("use_mag", True).value
    world_frame = p("world_frame", "enu").value
    fixed_frame = p("fixed_frame", "map").value
    publish_tf = p("publish_tf", False).value
    sync_mag = bool(p("sync_mag", False).value)
    try:
        if world_frame != "enu":
            raise TrackerError(f"world_frame {world_frame!r}: only 'enu' (map is ENU) is supported")
        date_text = p("date", "").value
        when = dt.date.fromisoformat(date_text) if date_text else dt.date.today()
        place = place_from_parameters(
            p("db", "").value,
            p("latitude", math.nan).value,
            p("longitude", math.nan).value,
            p("crs", "").value,
        )
        heading, reference = heading_from_parameters(
            place, when, p("declination", math.nan).value, p("meridian_convergence", math.nan).value
        )
        rate, mag_rate = p("rate", 0.0).value, p("mag_rate", 0.0).value
        config = OrientationFilterConfig(
            # 0: estimated from the stamps (a browser's 60 Hz is no 200 Hz phone)
            rate_hz=rate or None,
            mag_rate_hz=mag_rate or None,
            mode="9d" if use_mag else "6d",
            heading=heading,
            mag_reference=reference,
            tau_acc_s=p("tau_acc", 3.0).value,
            tau_mag_s=p("tau_mag", 9.0).value,
            smoothing_tau_s=p("smoothing_tau", 0.0).value,
        )
    except (TrackerError, ValueError) as err:
        return exit_at_start(node, f"orientation: {err}")

    def new_filter() -> tuple[ImuMagPairing[Imu], OrientationFilter]:
        orientation_filter = OrientationFilter(config)
        pairing: ImuMagPairing[Imu] = ImuMagPairing(
            orientation_filter, ImuMagPairingConfig(sync_mag=sync_mag)
        )
        return pairing, orientation_filter

    OrientationNode(node, new_filter, fixed_frame, publish_tf)
    log.info(
        f"orientation {config.mode} at {_rate(config.rate_hz, INITIAL_RATE_HZ)} into "
        f"{fixed_frame}, magnetometer at {_rate(config.mag_rate_hz, INITIAL_MAG_RATE_HZ)}: "
        f"declination {math.degrees(heading.declination_rad):.2f} deg, meridian convergence "
        f"{math.degrees(heading.meridian_convergence_rad):.2f} deg"
    )
    spin_until_shutdown(node)
    return 0


if __name__ == "__main__":
    sys.exit(main())
