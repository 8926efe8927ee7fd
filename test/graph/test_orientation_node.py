"""The orientation node in a real ROS 2 graph: a simulated phone bag played in by `cityar play`,
`/cityar/imu/data` recorded by another process, compared with `cityar orient` on the same data."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cityar_testing.motions import horizontal_turns
from cityar_testing.node_process import start_node, stop_node
from cityar_testing.sensor_data import (
    AACHEN_LAT_DEG,
    AACHEN_LON_DEG,
    CRS,
    DAY,
    angle_deg,
    write_sensor_bag,
)

ORIGIN_CRS_M = np.array([294000.0, 5628000.0, 180.0])


def orientation_params(mode_9d: bool) -> list[str]:
    return [
        "--ros-args",
        "-p", f"use_mag:={'true' if mode_9d else 'false'}",
        "-p", f"latitude:={AACHEN_LAT_DEG}",
        "-p", f"longitude:={AACHEN_LON_DEG}",
        "-p", f"crs:={CRS}",
        "-p", f"date:={DAY.isoformat()}",
        "-p", "rate:=200.0",
        "-p", "mag_rate:=50.0",
    ]  # fmt: skip


def write_csv(path: Path, rec) -> None:
    data = np.column_stack([rec.stamp_ns * 1e-9, rec.accel_mps2, rec.gyro_radps, rec.mag_t * 1e6])
    np.savetxt(
        path, data, fmt="%.17g", delimiter=",", header="t,ax,ay,az,gx,gy,gz,mx,my,mz", comments=""
    )


@pytest.mark.graph
def test_bag_in_orientation_out_equals_cityar_orient(tmp_path: Path, ros_env: dict[str, str]):
    from sensor_msgs.msg import Imu

    from cityar_testing.ros_listener import Listener

    traj, _ = horizontal_turns(n_turns=1, turn_s=4.0, pause_s=1.0, lead_s=1.5)
    rec, _ = write_sensor_bag(tmp_path / "bag", traj, seed=8, origin_crs_m=ORIGIN_CRS_M)
    node = start_node(
        "cityar_tracker.orientation.orientation_node",
        ros_env,
        *orientation_params(True),
        "-p",
        "sync_mag:=true",
    )
    player = None
    try:
        with Listener(ros_env, {"/cityar/imu/data": Imu}) as listener:
            # The first outputs are lost unless the node's publisher has found the listener.
            matched = listener.wait_for(
                lambda: listener.node.count_publishers("/cityar/imu/data") > 0, 30.0
            )
            assert matched, stop_node(node)
            time.sleep(0.5)
            player = start_node(
                "cityar_tracker.graph.bag_player", ros_env, str(tmp_path / "bag"),
                "--wait-subscribers", "20", "--quiet", "--topics",
                "/phone/imu/data_raw", "/phone/imu/mag",
            )  # fmt: skip
            n = rec.stamp_ns.size
            got = listener.wait_for(lambda: listener.count("/cityar/imu/data") >= n, 60.0)
            assert player.wait(timeout=60) == 0
            msgs = list(listener.messages["/cityar/imu/data"])
    finally:
        log = stop_node(node)
        if player is not None:
            stop_node(player)
    assert got, f"{len(msgs)} of {n} orientations came back; node log:\n{log[-2000:]}"
    assert "9d at 200 Hz into map" in log
    stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in msgs])
    np.testing.assert_array_equal(stamps, rec.stamp_ns)  # every sample, in order: rate kept
    quat = np.array(
        [[m.orientation.w, m.orientation.x, m.orientation.y, m.orientation.z] for m in msgs]
    )
    assert msgs[0].header.frame_id == "phone_imu"
    cov = np.array(msgs[-1].orientation_covariance).reshape(3, 3)
    assert np.all(np.diag(cov) > 0) and np.allclose(cov, cov.T)

    csv_in, csv_out = tmp_path / "imu.csv", tmp_path / "q.csv"
    write_csv(csv_in, rec)
    cli = [
        sys.executable, "-m", "cityar_tracker.cli", "orient", str(csv_in), "--out", str(csv_out),
        "--mode", "9d", "--rate", "200", "--mag-rate", "50", "--lat", str(AACHEN_LAT_DEG),
        "--lon", str(AACHEN_LON_DEG), "--alt", "0", "--date", DAY.isoformat(), "--crs", CRS,
    ]  # fmt: skip
    done = subprocess.run(cli, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    offline = np.loadtxt(csv_out, delimiter=",", skiprows=1)
    diff = angle_deg(offline[:, 1:], quat)
    print(
        f"\nnode vs cityar orient (9D over DDS): max {diff.max():.3f} deg, median "
        f"{np.median(diff):.4f} deg"
    )
    # The same core fed the same pairs: with sync_mag the node pairs each magnetometer reading
    # with the IMU sample the CSV pairs it with, whatever order DDS delivers them in.
    assert diff.max() < 1e-3
    # and both track the truth (absolute, grid north)
    assert np.median(angle_deg(quat[400:], rec.truth_quat[400:])) < 5.0
