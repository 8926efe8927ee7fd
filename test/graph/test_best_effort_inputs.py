"""Sensor inputs from best-effort publishers (the sensor-data QoS of most IMU and GNSS drivers and
phone apps): a simulated phone recording played best-effort into the orientation and position
nodes in a real ROS 2 graph still gives the orientation at the IMU's rate and positions."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from cityar_testing.motions import walk
from cityar_testing.node_process import start_node, stop_node
from cityar_testing.sensor_data import DAY, write_sensor_bag

# Outside the LOD4 building (its footprint spans x 7..17, y 7..12 in map): GNSS all the way.
ROUTE = [[25.0, 9.5], [21.0, 9.5]]


@pytest.mark.graph
def test_best_effort_imu_magnetometer_and_fix_reach_the_graph(
    tmp_path: Path, lod4_db: Path, ros_env: dict[str, str]
):
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import Imu

    from cityar_import.srs import transformer
    from cityar_store.city_store import CityStore
    from cityar_testing.ros_listener import Listener

    with CityStore(lod4_db) as store:
        origin = store.origin_model_m.copy()
    lon, lat = transformer(25832, 4326).transform(*origin[:2])
    traj, _ = walk(np.array(ROUTE), start_pause_s=3.0)
    rec, n_fixes = write_sensor_bag(
        tmp_path / "bag", traj, seed=21, origin_crs_m=origin, lat_lon_deg=(lat, lon)
    )
    common = ["--ros-args", "-p", f"db:={lod4_db}"]
    orientation = start_node(
        "cityar_tracker.orientation.orientation_node", ros_env, *common, "-p", "use_mag:=true",
        "-p", f"date:={DAY.isoformat()}",
    )  # fmt: skip
    position = start_node(
        "cityar_tracker.position.position_node", ros_env, *common, "-p", "skip_first_fixes:=0"
    )  # fmt: skip
    player = None
    outputs = {"/cityar/imu/data": Imu, "/cityar/position": PoseWithCovarianceStamped}
    try:
        with Listener(ros_env, outputs) as listener:
            ready = listener.wait_for(
                lambda: all(listener.node.count_publishers(t) > 0 for t in outputs), 30.0
            )
            assert ready, stop_node(orientation) + stop_node(position)
            player = start_node(
                "cityar_tracker.graph.bag_player", ros_env, str(tmp_path / "bag"),
                "--best-effort", "--wait-subscribers", "20", "--delay", "2.0", "--quiet",
                "--topics", "/phone/imu/data_raw", "/phone/imu/mag", "/phone/fix",
                "/phone/fix/satellites",
            )  # fmt: skip
            assert player.wait(timeout=90) == 0
            n = rec.stamp_ns.size
            listener.wait_for(lambda: listener.count("/cityar/imu/data") >= n, 20.0)
            time.sleep(1.0)
            n_orientation = listener.count("/cityar/imu/data")
            n_positions = listener.count("/cityar/position")
    finally:
        log = stop_node(orientation) + stop_node(position)
        if player is not None:
            stop_node(player)
    # The nodes saw best-effort publishers and subscribed so (a reliable subscription would
    # have received nothing at all).
    assert "/phone/imu/data_raw: publishers are best-effort" in log, log[-3000:]
    assert "/phone/fix: publishers are best-effort" in log, log[-3000:]
    # Best effort on loopback loses little; the subscription switches before the first sample
    # (the player waits 2 s), so nearly every sample gives an orientation.
    assert n_orientation >= 0.95 * n, (n_orientation, n, log[-2000:])
    assert n_positions >= n_fixes // 2, (n_positions, n_fixes, log[-2000:])
