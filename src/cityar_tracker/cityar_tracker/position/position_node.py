"""Position node: `/phone/fix` (+ `/phone/fix/satellites`) and `/cityar/imu/data` → `/cityar/position`.

PoseWithCovarianceStamped in ``fixed_frame`` (``map``): the coarse position (GNSS outdoors, PDR
indoors) with its covariance, and the orientation filter's latest orientation with its
covariance in the rotation block. The algorithm is ``position_estimator.PositionEstimator``; this
shell converts messages and reads the city DB (``db``): origin and CRS, terrain height,
building footprints, wall segments with the doors cut out, and the room at a point. With every
position it publishes the room the user is in on `/cityar/position/room` (std_msgs/String, the
room's gml:id; empty when in no room).

Parameters: ``db`` (path; without it ``crs`` and ``origin`` [x, y, z] in the CRS give the frame,
terrain height 0, no buildings), ``body_height`` (m), ``min_satellites``, ``skip_first_fixes``,
``average_fixes``, ``gnss_timeout`` (s), ``fixed_frame``, ``seed`` (particle filter).
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from dataclasses import replace

import numpy as np

from cityar_ros import topics
from cityar_tracker.errors import TrackerError

FIX_IN = topics.FIX
SATELLITES_IN = topics.FIX_SATELLITES
IMU_IN = topics.ORIENTATION
POSITION_OUT = topics.POSITION
ROOM_OUT = topics.POSITION_ROOM


def door_sills_xy(corners_map_m: list[np.ndarray]) -> np.ndarray:
    """Each door's bottom edge in map xy (D, 2, 2) from its 4 corners (map, m)."""
    sills = []
    for corners in corners_map_m:
        c = np.asarray(corners, np.float64).reshape(-1, 3)
        low = c[np.argsort(c[:, 2])[:2], :2]
        sills.append(low)
    return np.asarray(sills, np.float64).reshape(-1, 2, 2)


def estimator_from_store(store, config, rng):
    """A PositionEstimator on a CityStore: its frame, terrain, footprints, walls, rooms."""
    from cityar_store.errors import StoreError
    from cityar_tracker.position.pedestrian_dead_reckoning import cut_openings
    from cityar_tracker.position.position_estimator import PositionEstimator

    if store.srid <= 0:
        raise TrackerError(f"{store.path} has no CRS (srid); re-import it with one")
    footprints = [(f.building_id, f.polygon_map) for f in store.footprints()]
    walls = [store.wall_segments(bid) for bid, _ in footprints]
    walls_xy = np.concatenate(walls) if walls else np.zeros((0, 2, 2))
    doors = door_sills_xy([d.corners.corners_map_m for d in store.doors()])
    walls_xy = cut_openings(walls_xy, doors)
    last_height = {"z": 0.0}

    def terrain(x: float, y: float) -> float:
        # No terrain near: keep the last height.
        with contextlib.suppress(StoreError):
            last_height["z"] = store.terrain_height(x, y).terrain_z_map_m
        return last_height["z"]

    def room_at(x: float, y: float) -> str | None:
        z = terrain(x, y) + config.body_height_m
        try:
            decision = store.decide((x, y, z), in_map_frame=True)
        except StoreError:
            return None  # outside every city model: in no room
        return decision.room.gml_id if decision.room is not None else None

    estimator = PositionEstimator(
        f"EPSG:{store.srid}",
        store.origin_model_m,
        terrain,
        footprints,
        walls_xy,
        room_at,
        config,
        rng,
    )
    return estimator, len(footprints), len(walls_xy), len(doors)


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu, NavSatFix, NavSatStatus
    from std_msgs.msg import String, UInt8

    from cityar_ros.ros_conversions import ns_to_stamp, stamp_to_ns
    from cityar_ros.ros_env import apply_to_current_process, spin_until_shutdown
    from cityar_tracker.position.position_estimator import (
        GnssFix,
        PositionConfig,
        PositionEstimator,
    )

    apply_to_current_process()
    rclpy.init(args=sys.argv if argv is None else argv)
    node = rclpy.create_node("position")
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
    store = None
    try:
        if db:
            from cityar_store.city_store import CityStore
            from cityar_store.errors import StoreError

            try:
                store = CityStore(db, body_height_m=config.body_height_m)
                estimator, n_fp, n_walls, n_doors = estimator_from_store(store, config, rng)
            except StoreError as err:
                raise TrackerError(str(err)) from None
            log.info(f"{db}: {n_fp} buildings, {n_walls} wall segments, {n_doors} doors")
        else:
            crs = p("crs", "").value
            origin = list(p("origin", [0.0, 0.0, 0.0]).value)
            if not crs or len(origin) != 3:
                raise TrackerError("set db (the city DB), or crs and origin [x, y, z]")
            estimator = PositionEstimator(
                crs, origin, lambda x, y: 0.0, [], np.zeros((0, 2, 2)), None, config, rng
            )
    except TrackerError as err:
        log.fatal(f"position: {err}")
        node.destroy_node()
        rclpy.try_shutdown()
        return 2

    reliable = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(PoseWithCovarianceStamped, POSITION_OUT, reliable)
    room_pub = node.create_publisher(String, ROOM_OUT, reliable)
    state: dict = {"quat": None, "qcov": None, "sats": None, "room": None, "last": None}

    def publish(est) -> None:
        state["last"] = est
        out = PoseWithCovarianceStamped()
        out.header.stamp = ns_to_stamp(est.stamp_ns)
        out.header.frame_id = fixed_frame
        pos = out.pose.pose.position
        pos.x, pos.y, pos.z = (float(v) for v in est.position_map_m)
        cov = np.zeros((6, 6))
        cov[:3, :3] = est.covariance_m2
        if state["quat"] is None:
            out.pose.pose.orientation.w = 1.0
            cov[3:, 3:] = np.eye(3) * math.pi**2  # orientation unknown
        else:
            o = out.pose.pose.orientation
            o.x, o.y, o.z, o.w = state["quat"]
            cov[3:, 3:] = state["qcov"]
        out.pose.covariance = cov.ravel().tolist()
        pub.publish(out)
        room_pub.publish(String(data=est.room_id or ""))
        if est.room_id is not None and est.room_id != state.get("room"):
            log.info(f"in room {est.room_id} ({est.source})")
        state["room"] = est.room_id

    def to_fix(msg: NavSatFix, satellites: int | None) -> GnssFix:
        cov = msg.position_covariance
        known = msg.position_covariance_type != NavSatFix.COVARIANCE_TYPE_UNKNOWN
        std = math.sqrt(0.5 * (cov[0] + cov[4])) if known and cov[0] >= 0 else math.nan
        return GnssFix(
            stamp_to_ns(msg.header.stamp),
            msg.latitude,
            msg.longitude,
            msg.altitude,
            std,
            satellites,
            msg.status.status >= NavSatStatus.STATUS_FIX,
        )

    def on_fix(msg: NavSatFix) -> None:
        # UInt8 has no header: the count last received, if recent, goes with this fix (counts
        # change slowly; a wrong pairing shifts the >= 4 gate by a second at most).
        sats = state["sats"]
        recent = sats is not None and time.monotonic() - sats[0] < 2.0
        est = estimator.on_fix(to_fix(msg, sats[1] if recent else None))
        if est is not None:
            publish(est)

    def on_satellites(msg: UInt8) -> None:
        state["sats"] = (time.monotonic(), int(msg.data))

    def on_imu(msg: Imu) -> None:
        o = msg.orientation
        if msg.orientation_covariance[0] < 0:
            return  # no orientation: not the filter's output
        state["quat"] = (o.x, o.y, o.z, o.w)
        state["qcov"] = np.asarray(msg.orientation_covariance, np.float64).reshape(3, 3)
        a = msg.linear_acceleration
        stamp_ns = stamp_to_ns(msg.header.stamp)
        est = estimator.on_imu(stamp_ns, (a.x, a.y, a.z), np.array([o.w, o.x, o.y, o.z]))
        last = state["last"]
        if est is None and last is not None and stamp_ns - last.stamp_ns > 1_000_000_000:
            # Standing still indoors brings no steps: repeat the estimate at 1 Hz (data time).
            est = replace(last, stamp_ns=stamp_ns)
        if est is not None:
            publish(est)

    node.create_subscription(NavSatFix, FIX_IN, on_fix, reliable)
    node.create_subscription(UInt8, SATELLITES_IN, on_satellites, reliable)
    node.create_subscription(Imu, IMU_IN, on_imu, reliable)
    try:
        spin_until_shutdown(node)
    finally:
        if store is not None:
            store.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
