"""A simulated walk from outside into a building, through the sensors, the orientation filter and
the position estimator, with the true room at every estimate."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import shapely

from cityar_sim.phone_sensors import (
    geomagnetic_field_map_t,
    simulate_gnss,
    simulate_imu,
    simulate_magnetometer,
)
from cityar_testing.motions import walk
from cityar_testing.sensor_data import (
    AACHEN_LAT_DEG,
    AACHEN_LON_DEG,
    CRS,
    DAY,
    aachen_config,
    hold_onto,
)
from cityar_tracker.orientation.magnetic_model import HeadingCorrection, magnetic_reference
from cityar_tracker.orientation.orientation_filter import estimate_orientation
from cityar_tracker.position.position_estimator import GnssFix, PositionEstimate, PositionEstimator

ORIGIN_CRS_M = np.array([294000.0, 5628000.0, 180.0])


@dataclass
class WalkResult:
    estimates: list[PositionEstimate]
    true_xy: np.ndarray  # (len(estimates), 2) at the estimates' stamps
    entered_s: float  # when the truth first entered a room
    reseeds: int


def run_walk(
    waypoints_xy_m,
    footprints,
    walls,
    room_at,
    seed: int,
    start_pause_s: float = 15.0,
    origin_crs_m: np.ndarray = ORIGIN_CRS_M,
    lat_lon_deg: tuple[float, float] = (AACHEN_LAT_DEG, AACHEN_LON_DEG),
    estimator: PositionEstimator | None = None,
) -> WalkResult:
    """The walk's sensors (indoors within ``footprints``) into ``estimator``, by default one on
    ``footprints``, ``walls`` and ``room_at`` seeded with ``seed + 1``."""
    traj, _ = walk(np.asarray(waypoints_xy_m, float), start_pause_s=start_pause_s)
    polygons = [g for _, g in footprints]

    def indoor(p):
        return np.any([shapely.contains_xy(g, p[:, 0], p[:, 1]) for g in polygons], axis=0)

    rng = np.random.default_rng(seed)
    field = geomagnetic_field_map_t(*lat_lon_deg, float(origin_crs_m[2]), DAY, CRS)
    imu = simulate_imu(traj, rng)
    mag = simulate_magnetometer(traj, rng, field, indoor=indoor)
    gnss = simulate_gnss(traj, rng, CRS, origin_crs_m, indoor=indoor)
    mag_rows = hold_onto(imu.stamp_ns, mag.stamp_ns, mag.field_t)
    config = aachen_config("9d")
    if lat_lon_deg != (AACHEN_LAT_DEG, AACHEN_LON_DEG):
        config = replace(
            config,
            heading=HeadingCorrection.at(*lat_lon_deg, CRS, DAY, float(origin_crs_m[2])),
            mag_reference=magnetic_reference(*lat_lon_deg, float(origin_crs_m[2]), DAY),
        )
    track = estimate_orientation(imu.stamp_ns, imu.gyro_radps, imu.accel_mps2, mag_rows, config)
    est = estimator or PositionEstimator(
        CRS,
        origin_crs_m,
        lambda x, y: 0.0,
        footprints,
        walls,
        room_at,
        rng=np.random.default_rng(seed + 1),
    )
    events = [(int(s), 0, k) for k, s in enumerate(track.stamp_ns)]
    events += [(int(s), 1, k) for k, s in enumerate(gnss.stamp_ns)]
    events.sort()
    out: list[PositionEstimate] = []
    for _, kind, k in events:
        if kind == 0:
            e = est.on_imu(int(track.stamp_ns[k]), imu.accel_mps2[k], track.quat_map_from_imu[k])
        else:
            e = est.on_fix(
                GnssFix(
                    int(gnss.stamp_ns[k]),
                    float(gnss.lat_deg[k]),
                    float(gnss.lon_deg[k]),
                    float(gnss.alt_m[k]),
                    float(gnss.horizontal_std_m[k]),
                    int(gnss.satellites[k]),
                )
            )
        if e is not None:
            out.append(e)
    t_est = np.array([e.stamp_ns for e in out]) * 1e-9
    true_xy = np.stack([np.interp(t_est, traj.t_s, traj.position_map_m[:, i]) for i in (0, 1)], 1)
    inside = indoor(traj.position_map_m)
    entered = float(traj.t_s[np.argmax(inside)])
    return WalkResult(out, true_xy, entered, est.reseeds)


def room_score(result: WalkResult, room_at, after_s: float = 5.0) -> tuple[float, int]:
    """Fraction of estimates (from ``after_s`` after entering) whose room is the true one, over
    estimates whose true position lies in a room; and how many were scored."""
    good = n = 0
    for e, xy in zip(result.estimates, result.true_xy, strict=True):
        if e.stamp_ns * 1e-9 < result.entered_s + after_s:
            continue
        truth = room_at(float(xy[0]), float(xy[1]))
        if truth is None:
            continue
        n += 1
        good += int(e.room_id == truth)
    return (good / n if n else 0.0), n
