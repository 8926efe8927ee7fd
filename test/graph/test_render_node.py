"""The render node in a real ROS 2 graph: store node + render node + a driver, each a process.

The driver (this file run as a script) plays a camera looking at the LOD4 building's east door:
camera_info, poses and JPEG frames; it counts the overlay frames coming back, then picks the
image centre. Afterwards the render node is stopped with SIGINT and its .rrd is read back.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cityar_testing.node_process import start_node, stop_node

EXTERIOR_DOOR = "GML_93096bbb-5155-47fb-ae2c-e2f9327f3007"
# The east door's centre (model CRS, m) and its outward normal (thesis model, see test_store_node).
DOOR_CENTRE_MODEL_M = (458884.9, 5438352.5, 113.2)
DOOR_NORMAL = (1.0, 0.0, 0.0)
CAMERA_DISTANCE_M = 6.0
WIDTH, HEIGHT = 640, 480
K = [[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]
DIST = [0.05, -0.02, 0.0, 0.0, 0.0]
FRAMES_WANTED = 6


def t_map_from_cam_facing(centre_map_m: np.ndarray, normal: np.ndarray, distance_m: float):
    """camera_optical in map: ``distance_m`` along ``normal`` from ``centre``, looking back at it
    with the image's up towards +z."""
    z = -np.asarray(normal, float)
    y = -(np.array([0.0, 0.0, 1.0]) - z[2] * z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    t = np.eye(4)
    t[:3, :3] = np.c_[x, y, z]
    t[:3, 3] = np.asarray(centre_map_m) + distance_m * np.asarray(normal, float)
    return t


def _start(module: str, params: dict[str, Any], env: dict[str, str]) -> subprocess.Popen:
    args = [arg for name, value in params.items() for arg in ("-p", f"{name}:={value}")]
    return start_node(module, env, "--ros-args", *args)


@pytest.mark.graph
@pytest.mark.timeout(180)
def test_render_node_overlays_picks_and_logs(
    lod4_db: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    from cityar_render.rerun_logger import ENTITY_AUGMENTED, ENTITY_IMAGE, rrd_row_counts
    from cityar_store.city_store import CityStore

    with CityStore(lod4_db) as store:
        door_centre_map = store.to_map(DOOR_CENTRE_MODEL_M)
    t_map_from_cam = t_map_from_cam_facing(
        door_centre_map, np.array(DOOR_NORMAL), CAMERA_DISTANCE_M
    )
    rrd = tmp_path / "live.rrd"
    store = _start("cityar_store.store_node", {"db": lod4_db}, ros_env)
    render = _start(
        "cityar_render.render_node",
        {"rrd_path": rrd, "style": "shaded", "publish_overlay": True, "alpha": 0.8},
        ros_env,
    )
    try:
        spec = {"t_map_from_cam": t_map_from_cam.tolist(), "frames": FRAMES_WANTED}
        done = subprocess.run(
            [sys.executable, __file__, json.dumps(spec)],
            env=ros_env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == 0, done.stderr[-3000:]
        got = json.loads(done.stdout.strip().splitlines()[-1])
        assert render.poll() is None, "the render node died"
    finally:
        render_log = stop_node(render, signal.SIGINT)
        stop_node(store)
    assert render.returncode == 0, render_log[-3000:]

    # Overlays came back: the door (dark brown, shaded) at the centre, the sky untouched.
    assert got["overlays"] >= FRAMES_WANTED, render_log[-3000:]
    assert got["centre_changed"] and got["corner_unchanged"]
    pick = got["pick"]
    assert pick["success"], pick["message"]
    assert pick["object_id"] == EXTERIOR_DOOR and pick["object_class"] == "Door"
    assert json.loads(pick["info_json"])  # the store's info came through
    np.testing.assert_allclose(pick["point"], door_centre_map, atol=0.05)
    assert not got["pick_sky"]["success"] and "no model object" in got["pick_sky"]["message"]

    # The .rrd is complete after SIGINT: one augmented frame per overlay sent.
    counts = rrd_row_counts(rrd)
    assert counts["/" + ENTITY_AUGMENTED] == got["overlays"]
    assert counts["/" + ENTITY_IMAGE] == got["frames_sent"]
    assert counts["/world/model"] == 1
    assert "augmented" in render_log and "scene: outside" in render_log


def _driver(spec: dict[str, Any]) -> dict[str, Any]:
    """Publish camera_info, poses and frames until enough overlays came back, then pick."""
    import cv2
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from scipy.spatial.transform import Rotation
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image

    from cityar_msgs.srv import Pick
    from cityar_ros.ros_env import apply_to_current_process

    apply_to_current_process()
    rclpy.init()
    node = rclpy.create_node("render_test_driver")
    qos = QoSProfile(depth=30, reliability=ReliabilityPolicy.RELIABLE)
    info_pub = node.create_publisher(CameraInfo, "/phone/camera/camera_info", qos)
    pose_pub = node.create_publisher(PoseStamped, "/cityar/camera_pose", qos)
    image_pub = node.create_publisher(CompressedImage, "/phone/camera/image_raw/compressed", qos)
    overlays: list[Image] = []
    node.create_subscription(Image, "/cityar/overlay/image_raw", overlays.append, qos)
    pick_client = node.create_client(Pick, "/cityar/pick")

    t = np.asarray(spec["t_map_from_cam"])
    info = CameraInfo(width=WIDTH, height=HEIGHT, distortion_model="plumb_bob")
    info.k = np.asarray(K).ravel().tolist()
    info.d = list(DIST)
    pose = PoseStamped()
    pose.header.frame_id = "map"
    pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (float(c) for c in t[:3, 3])
    x, y, z, w = Rotation.from_matrix(t[:3, :3]).as_quat()
    o = pose.pose.orientation
    o.x, o.y, o.z, o.w = float(x), float(y), float(z), float(w)
    camera_rgb = np.full((HEIGHT, WIDTH, 3), (40, 90, 160), np.uint8)  # a blue sky
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(camera_rgb, cv2.COLOR_RGB2BGR))
    assert ok
    frames_sent = 0
    out: dict[str, Any] = {}
    try:
        deadline = time.monotonic() + 90
        while len(overlays) < spec["frames"] and time.monotonic() < deadline:
            stamp = node.get_clock().now().to_msg()
            info.header.stamp = pose.header.stamp = stamp
            info_pub.publish(info)
            pose_pub.publish(pose)
            if render_ready(node):
                frame = CompressedImage(format="jpeg", data=jpeg.tobytes())
                frame.header.stamp = stamp
                image_pub.publish(frame)
                frames_sent += 1
            end = time.monotonic() + 0.2
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.02)
        # Let the last frames through before counting.
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        out["overlays"] = len(overlays)
        out["frames_sent"] = frames_sent
        if overlays:
            last = np.frombuffer(overlays[-1].data, np.uint8).reshape(HEIGHT, WIDTH, 3)
            out["centre_changed"] = bool(
                np.abs(last[240, 320].astype(int) - camera_rgb[240, 320]).max() > 30
            )
            out["corner_unchanged"] = bool(
                np.abs(last[5, 5].astype(int) - camera_rgb[5, 5]).max() < 8
            )
        if not pick_client.wait_for_service(timeout_sec=20):
            raise RuntimeError("/cityar/pick did not appear")
        for key, (u, v) in (("pick", (319.5, 239.5)), ("pick_sky", (5.0, 5.0))):
            future = pick_client.call_async(Pick.Request(u=u, v=v))
            rclpy.spin_until_future_complete(node, future, timeout_sec=30)
            r = future.result()
            out[key] = {
                "success": r.success,
                "message": r.message,
                "object_id": r.object_id,
                "object_class": r.object_class,
                "info_json": r.info_json,
                "point": [r.point_map_m.x, r.point_map_m.y, r.point_map_m.z],
            }
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return out


def render_ready(node: Any) -> bool:
    """The render node subscribes the compressed frames (so none is sent into the void)."""
    return node.count_subscribers("/phone/camera/image_raw/compressed") > 0


if __name__ == "__main__":
    print(json.dumps(_driver(json.loads(sys.argv[1]))))
