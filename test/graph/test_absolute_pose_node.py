"""The absolute pose node in a real ROS graph: a rendered view of the LOD4 sample's room door,
its CameraInfo, the orientation and a coarse position are published from another process; the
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
from node_process import start_node, stop_node

pytestmark = pytest.mark.graph

DOOR_ID = "cityar-f1-12"
POSE_DIR = Path(__file__).resolve().parents[1] / "pose"


def _start(db: str, env: dict[str, str]) -> subprocess.Popen:
    return start_node("cityar_tracker.absolute_pose_node", env, "--ros-args", "-p", f"db:={db}")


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
    assert auto["position_err_m"] < 0.10 and auto["rotation_err_deg"] < 1.0, auto
    assert auto["n_points"] > 4  # the door's outline refined the four corners
    assert tapped["success"] and tapped["door_id"] == DOOR_ID
    assert tapped["position_err_m"] < 0.10, tapped
    assert not wrong["success"] and "not among the candidate doors" in wrong["message"]
    assert out["absolute_pose_msgs"] >= 2 and out["doors_msgs"] >= 3
    assert out["published_position_err_m"] < 0.10
    assert out["detections"] >= 1


def test_missing_database_parameter_is_an_error(ros_env: dict[str, str]) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "cityar_tracker.absolute_pose_node"],
        env=ros_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        rc = proc.wait(timeout=30)
    finally:
        log = stop_node(proc)
    assert rc == 2
    assert "db" in log and "required" in log


def _kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """4×4 rigid transform mapping src points onto dst (N×3)."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    u, _, vt = np.linalg.svd((src - cs).T @ (dst - cd))
    s = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))])
    r = vt.T @ s @ u.T
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = cd - r @ cs
    return t


def _client_main(db: str) -> dict[str, Any]:
    import cv2
    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from scipy.spatial.transform import Rotation
    from sensor_msgs.msg import CameraInfo, CompressedImage, Imu

    from cityar_msgs.msg import DoorDetections
    from cityar_msgs.srv import EstimateAbsolutePose
    from cityar_render.phone_camera import t_cam_from_imu
    from cityar_store.city_store import CityStore
    from cityar_tracker.pnp import invert_transform
    from cityar_tracker.ros_env import apply_to_current_process

    sys.path.insert(0, str(POSE_DIR))
    from door_scenes import door_corners_map_m, render_scene

    with CityStore(db) as store:
        door = next(d for d in store.doors() if d.gml_id == DOOR_ID)
        centre = door.corners.corners_map_m.mean(axis=0)
        inside = centre + 4.0 * door.corners.normal_map
        corners_map = store.opening_corners(DOOR_ID, inside).corners_map_m
    width_m = float(np.linalg.norm(corners_map[1] - corners_map[0]))
    height_m = float(np.linalg.norm(corners_map[0] - corners_map[3]))
    rng = np.random.default_rng(4)
    scene = render_scene(
        rng, kind="painted", distance_m=4.5, angle_deg=20.0, door_size_m=(width_m, height_m)
    )
    t_map_from_scene = _kabsch(door_corners_map_m(0.0, width_m, height_m), corners_map)
    t_cam_from_map = scene.t_cam_from_map @ invert_transform(t_map_from_scene)
    t_map_from_cam = invert_transform(t_cam_from_map)
    r_map_from_imu = t_map_from_cam[:3, :3] @ t_cam_from_imu("portrait")[:3, :3]
    q_xyzw = Rotation.from_matrix(r_map_from_imu).as_quat()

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
    info.header.frame_id = "camera_optical"
    info.width, info.height = scene.image.shape[1], scene.image.shape[0]
    info.distortion_model = "plumb_bob"
    info.d = [0.0] * 5
    info.k = scene.k.ravel().tolist()
    compressed = CompressedImage()
    compressed.header = info.header
    # The scene is already a JPEG; PNG carries it losslessly (a second JPEG pass moves this
    # scene's bottom corners onto a floor-tile line, a detector limit the pose tests cover).
    compressed.format = "png"
    compressed.data = cv2.imencode(".png", scene.image)[1].tobytes()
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
