"""The render node publishes the augmented frame as JPEG on /cityar/overlay/image_raw/compressed
(``publish_overlay_jpeg``) in a real graph with the store node: a camera facing the LOD4
building's east door gets frames back with the camera frame's header, the door drawn at the image
centre and the sky in the corner untouched."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cityar_testing.node_process import start_node, stop_node

pytestmark = pytest.mark.graph

# The east door's centre (model CRS, m) and its outward normal (as test_render_node).
DOOR_CENTRE_MODEL_M = (458884.9, 5438352.5, 113.2)
DOOR_NORMAL = np.array([1.0, 0.0, 0.0])
WIDTH, HEIGHT = 640, 480
K = [500.0, 0.0, 319.5, 0.0, 500.0, 239.5, 0.0, 0.0, 1.0]
SKY_RGB = (40, 90, 160)


@pytest.mark.timeout(180)
def test_the_augmented_frame_comes_out_as_jpeg(lod4_db: Path, ros_env: dict[str, str]) -> None:
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import CameraInfo, CompressedImage

    from cityar_ros.image_messages import image_from_compressed, jpeg_from_rgb
    from cityar_store.city_store import open_store
    from cityar_testing.ros_listener import Listener

    with open_store(lod4_db) as store:
        door_map_m = store.to_map(DOOR_CENTRE_MODEL_M)
    # camera_optical 6 m out of the door, looking back at it, image up = +z.
    r_map_from_cam = np.c_[np.cross([0.0, 0.0, -1.0], -DOOR_NORMAL), [0.0, 0.0, -1.0], -DOOR_NORMAL]
    position_map_m = door_map_m + 6.0 * DOOR_NORMAL
    topic = "/cityar/overlay/image_raw/compressed"
    store_node = start_node(
        "cityar_store.store_node", ros_env, "--ros-args", "-p", f"db:={lod4_db}"
    )
    render = start_node(
        "cityar_render.render_node",
        ros_env,
        "--ros-args",
        "-p",
        "publish_overlay_jpeg:=true",
        "-p",
        "alpha:=0.8",
    )
    try:
        with Listener(ros_env, {topic: CompressedImage}) as listener:
            node = listener.node
            info_pub = node.create_publisher(CameraInfo, "/phone/camera/camera_info", 30)
            pose_pub = node.create_publisher(PoseStamped, "/cityar/camera_pose", 30)
            image_pub = node.create_publisher(
                CompressedImage, "/phone/camera/image_raw/compressed", 30
            )
            info = CameraInfo(width=WIDTH, height=HEIGHT, distortion_model="plumb_bob", k=K)
            info.d = [0.0] * 5
            pose = PoseStamped()
            pose.header.frame_id = "map"
            p, o = pose.pose.position, pose.pose.orientation
            p.x, p.y, p.z = (float(c) for c in position_map_m)
            o.x, o.y, o.z, o.w = (float(c) for c in Rotation.from_matrix(r_map_from_cam).as_quat())
            sky = np.full((HEIGHT, WIDTH, 3), SKY_RGB, np.uint8)
            frame = CompressedImage(format="jpeg", data=jpeg_from_rgb(sky, 90))
            frame.header.frame_id = "camera_optical"
            sent_stamps = set()
            deadline = time.monotonic() + 120.0
            while not listener.count(topic) and time.monotonic() < deadline:
                stamp = node.get_clock().now().to_msg()
                info.header.stamp = pose.header.stamp = frame.header.stamp = stamp
                info_pub.publish(info)
                pose_pub.publish(pose)
                if image_pub.get_subscription_count():
                    image_pub.publish(frame)
                    sent_stamps.add((stamp.sec, stamp.nanosec))
                listener.wait_for(lambda: listener.count(topic) > 0, 0.2)
            assert listener.count(topic), stop_node(render)[-3000:]
            out = listener.messages[topic][0]
    finally:
        stop_node(render)
        stop_node(store_node)
    assert out.format == "jpeg" and out.header.frame_id == "camera_optical"
    assert (out.header.stamp.sec, out.header.stamp.nanosec) in sent_stamps
    augmented = image_from_compressed(out, "rgb")
    assert augmented.shape == (HEIGHT, WIDTH, 3)
    assert np.abs(augmented[240, 320].astype(int) - SKY_RGB).max() > 30  # the door
    assert np.abs(augmented[5, 5].astype(int) - SKY_RGB).max() < 10  # the sky
