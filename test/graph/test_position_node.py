"""Orientation and position nodes on the LOD4 sample building in a real ROS 2 graph: a simulated
walk from the street through the door into the room, played in from a bag."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import shapely

from cityar_testing.motions import walk
from cityar_testing.node_process import start_node, stop_node
from cityar_testing.sensor_data import DAY, write_sensor_bag

# Map frame of the LOD4 DB: the building spans x 7..17, y 7..12; its door is at x 16.9,
# y 9..10 (east wall); the room fills the inside.
ROUTE = [[19.5, 9.5], [11.0, 9.5], [11.0, 11.0], [14.0, 11.0]]
SKIP_FIRST_FIXES = 3


@pytest.mark.graph
def test_walk_into_the_lod4_room(tmp_path: Path, lod4_db: Path, ros_env: dict[str, str]):
    import pyproj
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import Imu
    from std_msgs.msg import String

    from cityar_store.city_store import CityStore
    from cityar_testing.ros_listener import Listener

    with CityStore(lod4_db) as store:
        origin = store.origin_model_m.copy()
        footprint = store.footprints()[0].polygon_map
        room_id = store.decide((12.0, 9.5, 1.6), in_map_frame=True).room.gml_id
    lon, lat = pyproj.Transformer.from_crs(25832, 4326, always_xy=True).transform(*origin[:2])

    def indoor(p):
        return shapely.contains_xy(footprint, p[:, 0], p[:, 1])

    traj, _ = walk(np.array(ROUTE), start_pause_s=4.0)
    rec, _ = write_sensor_bag(
        tmp_path / "bag", traj, seed=12, origin_crs_m=origin, indoor=indoor, lat_lon_deg=(lat, lon)
    )
    common = ["--ros-args", "-p", f"db:={lod4_db}"]
    orientation = start_node(
        "cityar_tracker.orientation.orientation_node", ros_env, *common, "-p", "use_mag:=true",
        "-p", f"date:={DAY.isoformat()}",
    )  # fmt: skip
    position = start_node(
        "cityar_tracker.position.position_node", ros_env, *common,
        "-p", f"skip_first_fixes:={SKIP_FIRST_FIXES}", "-p", "seed:=3",
    )  # fmt: skip
    player = None
    topics = {
        "/cityar/imu/data": Imu,
        "/cityar/position": PoseWithCovarianceStamped,
        "/cityar/position/room": String,
    }
    try:
        with Listener(ros_env, topics) as listener:
            ready = listener.wait_for(
                lambda: all(listener.node.count_publishers(t) > 0 for t in topics), 30.0
            )
            assert ready, stop_node(orientation) + stop_node(position)
            time.sleep(0.5)
            player = start_node(
                "cityar_tracker.graph.bag_player", ros_env, str(tmp_path / "bag"),
                "--wait-subscribers", "20", "--quiet", "--topics", "/phone/imu/data_raw",
                "/phone/imu/mag", "/phone/fix", "/phone/fix/satellites",
            )  # fmt: skip
            assert player.wait(timeout=90) == 0
            n = rec.stamp_ns.size
            listener.wait_for(lambda: listener.count("/cityar/imu/data") >= n, 20.0)
            time.sleep(1.0)
            imu = list(listener.messages["/cityar/imu/data"])
            poses = list(listener.messages["/cityar/position"])
            rooms = [m.data for m in listener.messages["/cityar/position/room"]]
    finally:
        log = stop_node(orientation) + stop_node(position)
        if player is not None:
            stop_node(player)
    assert len(imu) == n, log[-2000:]  # orientation at the IMU rate, nothing lost
    assert "1 buildings" in log and "doors" in log, log[-2000:]
    assert poses and len(rooms) == len(poses), log[-2000:]
    t_pose = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in poses])
    xyz = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z]
                    for m in poses])  # fmt: skip
    true_xy = np.stack([np.interp(t_pose, traj.t_s, traj.position_map_m[:, i]) for i in (0, 1)], 1)
    err = np.hypot(*(xyz[:, :2] - true_xy).T)
    cov = np.array([m.pose.covariance for m in poses]).reshape(-1, 6, 6)
    assert np.all(np.linalg.eigvalsh(cov[:, :3, :3]) > 0)
    assert poses[0].header.frame_id == "map"
    # GNSS outdoors: the first fixes are dropped, then one position per fix (or step).
    fix_times = t_pose[:5]
    assert fix_times[0] >= SKIP_FIRST_FIXES - 0.01
    assert np.all(np.abs(xyz[:, 2] - 1.6) < 0.5)  # terrain (0 in map) + body height
    entered = traj.t_s[np.argmax(indoor(traj.position_map_m))]
    inside = t_pose > entered + 5.0
    assert inside.sum() >= 3, (entered, t_pose[-5:], log[-3000:])
    right = np.mean([r == room_id for r, k in zip(rooms, inside, strict=True) if k])
    print(
        f"\nLOD4 walk: {len(poses)} positions, median error {np.median(err):.2f} m, room right "
        f"{right:.2f} of the time 5 s after entering ({inside.sum()} estimates)"
    )
    assert right >= 0.9
    assert np.median(err) < 4.0
