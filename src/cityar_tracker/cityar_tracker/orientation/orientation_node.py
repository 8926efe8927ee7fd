"""Orientation node: `/phone/imu/data_raw` (+ `/phone/imu/mag`) → `/cityar/imu/data`.

The output Imu carries the orientation of ``phone_imu`` in ``fixed_frame`` (``map``), its
covariance (rad², about the map axes), and the input's rates and accelerations unchanged, like
imu_tools' filters. The algorithm is ``orientation_filter.OrientationFilter``; this shell only
converts messages and parameters.

Parameters (imu_tools names where the job is the same): ``use_mag`` (true: 9D absolute; false:
6D relative, the magnetometer then only sets the initial heading), ``world_frame`` (``enu``
only), ``declination`` and ``meridian_convergence`` (rad; NaN: from the WMM / pyproj at the
place), the place as ``db`` (the city DB: its origin and CRS) or ``latitude``/``longitude``
(deg) with ``crs``, ``date`` (YYYY-MM-DD, empty: today), ``rate`` and ``mag_rate`` (Hz),
``tau_acc``/``tau_mag`` (s, VQF's time constants), ``smoothing_tau`` (s, EWMA of eq 2.27, 0 off),
``publish_tf`` and ``fixed_frame``, ``sync_mag`` (false; true: each IMU sample waits for the
magnetometer stream to pass its stamp, so a replay reproduces `cityar orient` exactly).

A magnetometer reading goes with the first IMU sample stamped after it (strictly: a reading and
a sample with one stamp may arrive in either order), which is the row it takes in a `cityar
orient` CSV; so the node and the command give the same quaternions.
"""

from __future__ import annotations

import datetime as dt
import math
import sys
import time
from collections import deque

import numpy as np

from cityar_ros import topics
from cityar_tracker.errors import TrackerError
from cityar_tracker.orientation.magnetic_model import (
    HeadingCorrection,
    MagneticReference,
    declination_rad,
    magnetic_reference,
    meridian_convergence_rad,
)

IMU_IN = topics.IMU_RAW
# How long (data time) the node waits for the first magnetometer reading before starting without,
# and, with `sync_mag`, for the magnetometer stream to pass an IMU sample's stamp.
FIRST_MAG_WAIT_NS = 1_000_000_000
SYNC_MAG_WAIT_NS = 100_000_000
MAG_IN = topics.MAG
IMU_OUT = topics.ORIENTATION


def place_from_parameters(
    db: str, latitude: float, longitude: float, crs: str
) -> tuple[float, float, float, str] | None:
    """(lat deg, lon deg, height m, CRS) of the model: from the DB origin, else the parameters;
    None when neither says."""
    if db:
        import pyproj

        from cityar_store.city_store import CityStore
        from cityar_store.errors import StoreError

        try:
            with CityStore(db) as store:
                origin, srid = store.origin_model_m, store.srid
        except StoreError as err:
            raise TrackerError(str(err)) from None
        if srid <= 0:
            raise TrackerError(f"{db} has no CRS (srid): set latitude/longitude/crs instead")
        to_wgs84 = pyproj.Transformer.from_crs(srid, "EPSG:4326", always_xy=True)
        lon, lat = to_wgs84.transform(origin[0], origin[1])
        return float(lat), float(lon), float(origin[2]), f"EPSG:{srid}"
    if math.isfinite(latitude) and math.isfinite(longitude):
        return latitude, longitude, 0.0, crs
    return None


def heading_from_parameters(
    place: tuple[float, float, float, str] | None,
    when: dt.date,
    declination: float,
    meridian_convergence: float,
) -> tuple[HeadingCorrection, MagneticReference | None]:
    """The magnetic → grid correction: explicit values win, else the models at ``place``."""
    reference = None
    if math.isfinite(declination):
        dec = declination
    elif place is not None:
        dec = declination_rad(place[0], place[1], place[2], when)
    else:
        dec = 0.0
    if math.isfinite(meridian_convergence):
        conv = meridian_convergence
    elif place is not None and place[3]:
        conv = meridian_convergence_rad(place[0], place[1], place[3])
    else:
        conv = 0.0
    if place is not None:
        reference = magnetic_reference(place[0], place[1], place[2], when)
    return HeadingCorrection(dec, conv), reference


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from geometry_msgs.msg import TransformStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu, MagneticField
    from tf2_msgs.msg import TFMessage

    from cityar_ros.ros_conversions import stamp_to_ns
    from cityar_ros.ros_env import apply_to_current_process, spin_until_shutdown
    from cityar_tracker.orientation.orientation_filter import (
        OrientationFilter,
        OrientationFilterConfig,
    )

    apply_to_current_process()
    rclpy.init(args=sys.argv if argv is None else argv)
    node = rclpy.create_node("orientation")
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
        config = OrientationFilterConfig(
            rate_hz=p("rate", 200.0).value,
            mag_rate_hz=p("mag_rate", 50.0).value,
            mode="9d" if use_mag else "6d",
            heading=heading,
            mag_reference=reference,
            tau_acc_s=p("tau_acc", 3.0).value,
            tau_mag_s=p("tau_mag", 9.0).value,
            smoothing_tau_s=p("smoothing_tau", 0.0).value,
        )
    except (TrackerError, ValueError) as err:
        log.fatal(f"orientation: {err}")
        node.destroy_node()
        rclpy.try_shutdown()
        return 2
    filt = OrientationFilter(config)
    pending_mag: deque[tuple[int, np.ndarray]] = deque(maxlen=64)

    reliable = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
    imu_pub = node.create_publisher(Imu, IMU_OUT, reliable)
    tf_pub = node.create_publisher(TFMessage, "/tf", 100) if publish_tf else None
    reported = {"dropped": 0, "gap": 0}

    # IMU samples wait in `held` for the magnetometer: a reading pairs with the first IMU sample
    # stamped after it (as `cityar orient` pairs them in a CSV), and one may arrive a moment after
    # that sample. Until the first reading is in, samples are held (at most FIRST_MAG_WAIT_NS of
    # data time), since the first heading comes from it. With `sync_mag` every sample waits until
    # the magnetometer stream has passed its stamp (at most SYNC_MAG_WAIT_NS): replays then give
    # exactly the offline quaternions, at the cost of up to one magnetometer period of latency.
    held: deque[Imu] = deque()
    started = [False]
    last_mag_ns = [-1]

    def drain() -> None:
        while held:
            if started[0] and not sync_mag:
                process(held.popleft())
                continue
            first_ns = stamp_to_ns(held[0].header.stamp)
            waited_ns = stamp_to_ns(held[-1].header.stamp) - first_ns
            limit_ns = SYNC_MAG_WAIT_NS if started[0] else FIRST_MAG_WAIT_NS
            if last_mag_ns[0] < first_ns and waited_ns <= limit_ns:
                return
            started[0] = True
            process(held.popleft())

    last_input = [time.monotonic()]

    def flush_stalled() -> None:
        # The streams paused (end of a replay, a stalled magnetometer): process what waits.
        if held and time.monotonic() - last_input[0] > SYNC_MAG_WAIT_NS / 1e9:
            started[0] = True
            while held:
                process(held.popleft())

    def on_mag(msg: MagneticField) -> None:
        last_input[0] = time.monotonic()
        f = msg.magnetic_field
        stamp_ns = stamp_to_ns(msg.header.stamp)
        pending_mag.append((stamp_ns, np.array([f.x, f.y, f.z])))
        last_mag_ns[0] = max(last_mag_ns[0], stamp_ns)
        drain()

    def on_imu(msg: Imu) -> None:
        last_input[0] = time.monotonic()
        held.append(msg)
        drain()

    def process(msg: Imu) -> None:
        stamp_ns = stamp_to_ns(msg.header.stamp)
        mag = None
        while pending_mag and pending_mag[0][0] < stamp_ns:
            mag = pending_mag.popleft()[1]
        w, a = msg.angular_velocity, msg.linear_acceleration
        est = filt.update(stamp_ns, np.array([w.x, w.y, w.z]), np.array([a.x, a.y, a.z]), mag)
        drops = filt.drops
        if drops.dropped != reported["dropped"] or drops.gap != reported["gap"]:
            reported.update(dropped=drops.dropped, gap=drops.gap)
            log.warning(
                f"IMU input: {drops.dropped} dropped (non-finite {drops.non_finite}, zero-norm "
                f"{drops.zero_norm}, duplicate {drops.duplicate}, out-of-order "
                f"{drops.out_of_order}), {drops.gap} gaps",
                throttle_duration_sec=5.0,
            )
        if est is None:
            return
        qw, qx, qy, qz = (float(v) for v in est.quat_map_from_imu)
        out = Imu()
        out.header = msg.header
        out.orientation.x, out.orientation.y, out.orientation.z, out.orientation.w = qx, qy, qz, qw
        out.orientation_covariance = est.covariance_rad2.ravel().tolist()
        out.angular_velocity = msg.angular_velocity
        out.angular_velocity_covariance = msg.angular_velocity_covariance
        out.linear_acceleration = msg.linear_acceleration
        out.linear_acceleration_covariance = msg.linear_acceleration_covariance
        imu_pub.publish(out)
        if tf_pub is not None:
            tf = TransformStamped()
            tf.header.stamp = msg.header.stamp
            tf.header.frame_id = fixed_frame
            tf.child_frame_id = msg.header.frame_id or "phone_imu"
            tf.transform.rotation = out.orientation
            tf_pub.publish(TFMessage(transforms=[tf]))

    node.create_timer(0.05, flush_stalled)
    node.create_subscription(Imu, IMU_IN, on_imu, reliable)
    node.create_subscription(MagneticField, MAG_IN, on_mag, reliable)
    log.info(
        f"orientation {config.mode} at {config.rate_hz:.0f} Hz into {fixed_frame}: declination "
        f"{math.degrees(heading.declination_rad):.2f} deg, meridian convergence "
        f"{math.degrees(heading.meridian_convergence_rad):.2f} deg"
    )
    spin_until_shutdown(node)
    return 0


if __name__ == "__main__":
    sys.exit(main())
