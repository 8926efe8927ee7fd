"""Textures through the ROS graph: store node + render node + a driver, each a process.

The model is one south-facing wall with a checkerboard texture (written by the test). The driver
(this file run as a script) plays a camera 6 m south of the wall looking at it — camera_info,
poses and raw grey frames — and keeps the last augmented frame the render node publishes; each
quadrant of the texture must show where it lies on the wall. The texture then comes through the
store's SelectScene answer (MeshBatch ``st``, ``texture_path``), as ``cityar launch`` runs it.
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

WIDTH, HEIGHT = 640, 480
K = [[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]
GREY = 100
OVERLAYS_WANTED = 3


def _start(module: str, params: dict[str, Any], env: dict[str, str]) -> subprocess.Popen:
    args = [arg for name, value in params.items() for arg in ("-p", f"{name}:={value}")]
    return start_node(module, env, "--ros-args", *args)


@pytest.mark.graph
@pytest.mark.timeout(180)
def test_the_render_node_draws_the_store_s_texture(tmp_path: Path, ros_env: dict[str, str]) -> None:
    from cityar_store.city_store import CityStore
    from cityar_testing.overlay_scenes import t_cam_from_map_looking_north
    from cityar_testing.textured_wall import (
        QUADRANT_OFFSETS_M,
        QUADRANTS,
        import_textured_wall,
        wall_centre_model_m,
    )

    db = import_textured_wall(tmp_path)
    with CityStore(db) as store:
        centre_map = store.to_map(wall_centre_model_m())
    t_cam_from_map = t_cam_from_map_looking_north(tuple(centre_map - (0.0, 6.0, 0.0)))
    last_overlay = tmp_path / "overlay.npy"
    store = _start("cityar_store.store_node", {"db": db}, ros_env)
    render = _start(
        "cityar_render.render_node",
        {"style": "shaded", "alpha": 1.0, "use_sun": False, "publish_overlay": True},
        ros_env,
    )
    try:
        spec = {
            "t_map_from_cam": np.linalg.inv(t_cam_from_map).tolist(),
            "overlays": OVERLAYS_WANTED,
            "out": str(last_overlay),
        }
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
    assert got["overlays"] >= OVERLAYS_WANTED, render_log[-3000:]
    assert "1 textured batches" in render_log, render_log[-3000:]
    assert "not readable on this machine" not in render_log

    overlay = np.load(last_overlay).astype(int)
    assert np.abs(overlay[5, 5] - GREY).max() < 3  # beside the wall: the camera frame
    for name, (east_m, up_m) in QUADRANT_OFFSETS_M.items():
        p = (
            t_cam_from_map[:3, :3] @ (centre_map + np.array((east_m, 0.0, up_m)))
            + t_cam_from_map[:3, 3]
        )
        u, v, w = np.asarray(K) @ p
        rgb = overlay[round(v / w), round(u / w)]
        # Shading scales the texture's colour: each quadrant keeps its bright channels bright
        # and its dark ones dark.
        want = np.asarray(QUADRANTS[name])
        assert rgb[want > 0].min() > 120 and (rgb[want == 0].max(initial=0) < 40), (name, rgb)


def _driver(spec: dict[str, Any]) -> dict[str, Any]:
    """Publish camera_info, poses and raw frames until enough overlays came back; save the last."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from scipy.spatial.transform import Rotation
    from sensor_msgs.msg import CameraInfo, Image

    from cityar_ros.ros_env import apply_to_current_process

    apply_to_current_process()
    rclpy.init()
    node = rclpy.create_node("textured_render_test_driver")
    qos = QoSProfile(depth=30, reliability=ReliabilityPolicy.RELIABLE)
    info_pub = node.create_publisher(CameraInfo, "/phone/camera/camera_info", qos)
    pose_pub = node.create_publisher(PoseStamped, "/cityar/camera_pose", qos)
    image_pub = node.create_publisher(Image, "/phone/camera/image_raw", qos)
    overlays: list[Image] = []
    node.create_subscription(Image, "/cityar/overlay/image_raw", overlays.append, qos)

    t = np.asarray(spec["t_map_from_cam"])
    info = CameraInfo(width=WIDTH, height=HEIGHT, distortion_model="plumb_bob")
    info.k = np.asarray(K).ravel().tolist()
    info.d = [0.0] * 5
    pose = PoseStamped()
    pose.header.frame_id = "map"
    pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (float(c) for c in t[:3, 3])
    x, y, z, w = Rotation.from_matrix(t[:3, :3]).as_quat()
    o = pose.pose.orientation
    o.x, o.y, o.z, o.w = float(x), float(y), float(z), float(w)
    frame = Image(height=HEIGHT, width=WIDTH, encoding="rgb8", step=3 * WIDTH)
    frame.data = np.full((HEIGHT, WIDTH, 3), GREY, np.uint8).tobytes()
    try:
        deadline = time.monotonic() + 90
        while len(overlays) < spec["overlays"] and time.monotonic() < deadline:
            stamp = node.get_clock().now().to_msg()
            info.header.stamp = pose.header.stamp = frame.header.stamp = stamp
            info_pub.publish(info)
            pose_pub.publish(pose)
            if node.count_subscribers("/phone/camera/image_raw") > 0:
                image_pub.publish(frame)
            end = time.monotonic() + 0.2
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.02)
        if overlays:
            last = np.frombuffer(overlays[-1].data, np.uint8).reshape(HEIGHT, WIDTH, 3)
            np.save(spec["out"], last)
        return {"overlays": len(overlays)}
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    print(json.dumps(_driver(json.loads(sys.argv[1]))))
