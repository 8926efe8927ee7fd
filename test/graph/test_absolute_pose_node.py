"""The absolute pose node in a real ROS graph: a frame of the shipped door-approach bag (the
simulator's view of the LOD4 sample's room door), its CameraInfo, the orientation and a coarse
position are published from another process; the
service and the published topics give the camera pose (run as a script, this file is that
client)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cityar_ros.ros_env import EXIT_PERMANENT
from cityar_testing.node_process import start_node, stop_node

pytestmark = pytest.mark.graph

DOOR_ID = "cityar-f1-12"
BAG = Path(__file__).resolve().parents[2] / "bags" / "door_approach_lod4"
# A frame 5.7 m from the door, seen at an angle past its reveal.
FRAME = 65


def _start(db: str, env: dict[str, str]) -> subprocess.Popen:
    return start_node(
        "cityar_tracker.absolute_pose.absolute_pose_node", env, "--ros-args", "-p", f"db:={db}"
    )


def test_pose_from_the_graph(lod4_db: Path, ros_env: dict[str, str]) -> None:
    node = _start(str(lod4_db), ros_env)
    try:
        client = subprocess.run(
            [sys.executable, __file__, str(lod4_db)],
            env=ros_env,
            capture_output=True,
            text=True,
            timeout=90,
        )
    finally:
        log = stop_node(node)
    assert client.returncode == 0, client.stderr + log
    out: dict[str, Any] = json.loads(client.stdout.strip().splitlines()[-1])
    auto, tapped, wrong = out["auto"], out["tapped"], out["wrong_id"]
    assert auto["success"], auto["message"]
    assert auto["door_id"] == DOOR_ID
    assert auto["position_err_m"] < 0.05 and auto["rotation_err_deg"] < 0.5, auto
    assert auto["n_points"] > 4  # the room's edges refined the four corners
    assert tapped["success"] and tapped["door_id"] == DOOR_ID
    assert tapped["position_err_m"] < 0.05, tapped
    assert not wrong["success"] and "not among the candidate doors" in wrong["message"]
    assert out["absolute_pose_msgs"] >= 2 and out["doors_msgs"] >= 3
    assert out["published_position_err_m"] < 0.05
    assert out["detections"] >= 1


def test_missing_database_parameter_is_an_error(ros_env: dict[str, str]) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "cityar_tracker.absolute_pose.absolute_pose_node"],
        env=ros_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        rc = proc.wait(timeout=30)
    finally:
        log = stop_node(proc)
    assert rc == EXIT_PERMANENT
    assert "db" in log and "required" in log


def _bag_frame(index: int) -> tuple[Any, Any, np.ndarray, np.ndarray]:
    """Frame ``index`` of the shipped door-approach bag (the simulator's render of the LOD4
    model): its CompressedImage, CameraInfo, the true t_map_from_cam and the true IMU
    orientation (x, y, z, w) at its stamp."""
    from scipy.spatial.transform import Rotation

    from cityar_tracker.graph.graph_scoring import open_bag

    topics = ("/phone/camera/image_raw/compressed", "/phone/camera/camera_info")
    truth_topics = ("/ground_truth/camera_pose", "/ground_truth/imu_pose")
    got: dict[str, list] = {t: [] for t in topics + truth_topics}
    with open_bag(BAG) as reader:
        conns = [c for c in reader.connections if c.topic in got]
        for conn, _, raw in reader.messages(connections=conns):
            got[conn.topic].append(reader.deserialize(raw, conn.msgtype))
    image, info = got[topics[0]][index], got[topics[1]][index]
    stamp = image.header.stamp.sec * 10**9 + image.header.stamp.nanosec

    def at_stamp(msgs: list) -> Any:
        return min(
            msgs, key=lambda m: abs(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec - stamp)
        )

    cam, imu = at_stamp(got[truth_topics[0]]), at_stamp(got[truth_topics[1]])
    q = cam.pose.orientation
    t_map_from_cam = np.eye(4)
    t_map_from_cam[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    t_map_from_cam[:3, 3] = [cam.pose.position.x, cam.pose.position.y, cam.pose.position.z]
    o = imu.pose.orientation
    return image, info, t_map_from_cam, np.array([o.x, o.y, o.z, o.w])


def _client_main(db: str) -> dict[str, Any]:
    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from scipy.spatial.transform import Rotation
    from sensor_msgs.msg import CameraInfo, CompressedImage, Imu

    from cityar_msgs.msg import DoorDetections
    from cityar_msgs.srv import EstimateAbsolutePose
    from cityar_ros.ros_env import apply_to_current_process

    bag_image, bag_info, t_map_from_cam, q_xyzw = _bag_frame(FRAME)
    apply_to_current_process()
    rclpy.init()
    node = rclpy.create_node("absolute_pose_test_client")
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    image_pub = node.create_publisher(CompressedImage, "/phone/camera/image_raw/compressed", 5)
    info_pub = node.create_publisher(CameraInfo, "/phone/camera/camera_info", 5)
    imu_pub = node.create_publisher(Imu, "/cityar/imu/data", 50)
    position_pub = node.create_publisher(PoseWithCovarianceStamped, "/cityar/position", reliable)
    got: dict[str, list] = {"pose": [], "doors": []}
    node.create_subscription(
        PoseWithCovarianceStamped, "/cityar/absolute_pose", got["pose"].append, reliable
    )
    node.create_subscription(DoorDetections, "/cityar/doors", got["doors"].append, reliable)
    client = node.create_client(EstimateAbsolutePose, "/cityar/estimate_absolute_pose")
    deadline = time.monotonic() + 40
    while not client.wait_for_service(timeout_sec=0.5):
        if time.monotonic() > deadline:
            raise SystemExit("the absolute pose service did not come up")
    stamp = node.get_clock().now().to_msg()
    info = CameraInfo()
    info.header.stamp = stamp
    info.header.frame_id = bag_info.header.frame_id
    info.width, info.height = int(bag_info.width), int(bag_info.height)
    info.distortion_model = bag_info.distortion_model
    info.d = [float(v) for v in bag_info.d]
    info.k = [float(v) for v in bag_info.k]
    compressed = CompressedImage()
    compressed.header = info.header
    compressed.format = bag_image.format
    compressed.data = bytes(bag_image.data)
    imu = Imu()
    imu.header.stamp = stamp
    imu.header.frame_id = "phone_imu"
    imu.orientation.x, imu.orientation.y, imu.orientation.z, imu.orientation.w = map(float, q_xyzw)
    position = PoseWithCovarianceStamped()
    position.header.stamp = stamp
    position.header.frame_id = "map"
    coarse = t_map_from_cam[:3, 3] + np.array([0.8, -0.6, 0.3])
    position.pose.pose.position.x, position.pose.pose.position.y = (
        float(coarse[0]),
        float(coarse[1]),
    )
    position.pose.pose.position.z = float(coarse[2])
    position.pose.covariance = (np.eye(6) * 1.5**2).ravel().tolist()

    def spin_for(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)

    # Publish until the node's subscriptions have matched, then a little longer.
    end = time.monotonic() + 20
    while image_pub.get_subscription_count() == 0 or imu_pub.get_subscription_count() == 0:
        spin_for(0.1)
        if time.monotonic() > end:
            raise SystemExit("the node never subscribed")
    for _ in range(5):
        info_pub.publish(info)
        imu_pub.publish(imu)
        position_pub.publish(position)
        image_pub.publish(compressed)
        spin_for(0.1)

    def call(request) -> Any:
        future = client.call_async(request)
        end = time.monotonic() + 30
        while not future.done():
            rclpy.spin_once(node, timeout_sec=0.05)
            if time.monotonic() > end:
                raise SystemExit("service call timed out")
        return future.result()

    def summary(response) -> dict[str, Any]:
        out = {
            "success": response.success,
            "message": response.message,
            "door_id": response.door_id,
            "n_points": response.n_points,
            "latency_ms": response.latency_ms,
            "detections": len(response.detections.doors),
        }
        if response.success:
            p = response.pose.pose.pose.position
            o = response.pose.pose.pose.orientation
            r = Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix()
            out["position_err_m"] = float(np.linalg.norm([p.x, p.y, p.z] - t_map_from_cam[:3, 3]))
            cos = (np.trace(r.T @ t_map_from_cam[:3, :3]) - 1) / 2
            out["rotation_err_deg"] = float(np.degrees(np.arccos(np.clip(cos, -1, 1))))
        return out

    auto_request = EstimateAbsolutePose.Request()
    auto_request.use_latest_image = True
    auto = summary(call(auto_request))
    tap_request = EstimateAbsolutePose.Request()
    tap_request.compressed_image = compressed
    tap_request.camera_info = info
    tap_request.door_id = DOOR_ID
    tapped = summary(call(tap_request))
    wrong_request = EstimateAbsolutePose.Request()
    wrong_request.use_latest_image = True
    wrong_request.door_id = "no-such-door"
    wrong = summary(call(wrong_request))
    spin_for(1.0)
    published_err = float("inf")
    if got["pose"]:
        p = got["pose"][0].pose.pose.position
        published_err = float(np.linalg.norm([p.x, p.y, p.z] - t_map_from_cam[:3, 3]))
    result = {
        "auto": auto,
        "tapped": tapped,
        "wrong_id": wrong,
        "absolute_pose_msgs": len(got["pose"]),
        "doors_msgs": len(got["doors"]),
        "detections": max((len(d.doors) for d in got["doors"]), default=0),
        "published_position_err_m": published_err,
    }
    node.destroy_node()
    rclpy.try_shutdown()
    return result


if __name__ == "__main__":
    print(json.dumps(_client_main(sys.argv[1])))
