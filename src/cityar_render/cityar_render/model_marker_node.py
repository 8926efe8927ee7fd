"""Model-marker node: the city model the store selects around the camera, for rviz2 and Foxglove.

Run: ``python -m cityar_render.model_marker_node [--ros-args -p pose_topic:=/ground_truth/camera_pose]``

Subscribes ``pose_topic`` (``/cityar/camera_pose``, PoseStamped, ``camera_optical`` in ``map``);
asks ``/cityar/store/select_scene`` for the scene around the camera as the render node does (at
the first pose, again when the camera left the selection's neighbourhood: ``scene_follow``) and
publishes it on ``/cityar/model/markers`` (visualization_msgs/MarkerArray: a DELETEALL, then one
TRIANGLE_LIST per material in ``map``, ``cityar_ros.model_markers``), latched (reliable, transient
local, depth 1: a viewer started later gets the current model), again only when the selection
holds other objects. The markers carry the stamp of the pose they were selected at.

Parameters: ``pose_topic``, ``scene_radius_m`` (0 = the store's default), ``reselect_distance_m``
(5.0), ``reselect_distance_indoor_m`` (1.0).
"""

from __future__ import annotations

import sys
import time
from functools import partial
from typing import Any

import numpy as np

from cityar_render.scene_follow import SceneFollow
from cityar_ros import topics
from cityar_ros.errors import RosError

PARAMETERS = (
    ("pose_topic", topics.CAMERA_POSE),
    ("scene_radius_m", 0.0),
    ("reselect_distance_m", 5.0),
    ("reselect_distance_indoor_m", 1.0),
)
# Selections are in the map frame (SelectScene with in_map_frame), so are the markers.
MAP_FRAME = "map"


class ModelMarkerNode:
    """The node's ROS side: poses → selection requests (when ``follow`` wants one), answers →
    markers (when the objects changed)."""

    def __init__(self, node: Any, follow: SceneFollow, pose_topic: str, radius_m: float) -> None:
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from visualization_msgs.msg import MarkerArray

        from cityar_msgs.srv import SelectScene

        self._log = node.get_logger()
        self._follow = follow
        self._radius_m = radius_m
        self._selecting: Any = None
        self._warned_store = False
        self._client = node.create_client(SelectScene, topics.SELECT_SCENE)
        latched = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self._markers_pub = node.create_publisher(MarkerArray, topics.MODEL_MARKERS, latched)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(PoseStamped, pose_topic, self.on_pose, reliable)

    def on_pose(self, msg: Any) -> None:
        from cityar_msgs.srv import SelectScene

        p = msg.pose.position
        position_map_m = np.array([p.x, p.y, p.z])
        if self._selecting is not None or not np.all(np.isfinite(position_map_m)):
            return
        if not self._follow.wants_scene(position_map_m, time.monotonic()):
            return
        if not self._client.service_is_ready():
            if not self._warned_store:
                self._warned_store = True
                self._log.warning(f"waiting for {topics.SELECT_SCENE}: no model markers until then")
            return
        req = SelectScene.Request()
        req.position.x, req.position.y, req.position.z = (float(c) for c in position_map_m)
        req.in_map_frame = True
        req.radius_m = self._radius_m
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self._selecting = self._client.call_async(req)
        self._selecting.add_done_callback(partial(self._selected, position_map_m, stamp_ns))

    def _selected(self, position_map_m: np.ndarray, stamp_ns: int, future: Any) -> None:
        from cityar_ros.model_markers import triangle_list_markers

        self._selecting = None
        response = future.result()
        if response is None or not response.success:
            self._follow.refused(position_map_m, time.monotonic())
            why = "no response" if response is None else response.message
            self._log.error(f"select_scene at {np.round(position_map_m, 2).tolist()}: {why}")
            return
        batches = [
            (np.frombuffer(b.vertices_map_m, np.float32).reshape(-1, 3), tuple(b.diffuse_rgba))
            for b in response.batches
        ]
        triangles = sum(len(v) // 3 for v, _ in batches)
        if not self._follow.selected(
            position_map_m, response.selection_case, tuple(response.object_ids), triangles
        ):
            return
        try:
            markers = triangle_list_markers(batches, MAP_FRAME, stamp_ns)
        except RosError as err:
            self._log.error(f"scene from the store is unusable for markers: {err}")
            return
        self._markers_pub.publish(markers)
        self._log.info(
            f"model markers: {response.selection_case}, {len(response.object_ids)} objects, "
            f"{triangles} triangles in {len(markers.markers) - 1} materials"
        )


def main(argv: list[str] | None = None) -> int:
    from cityar_ros.ros_env import spin_until_shutdown, start_node

    node = start_node("model_marker", argv)
    p = {name: node.declare_parameter(name, default).value for name, default in PARAMETERS}
    follow = SceneFollow(
        reselect_distance_m=float(p["reselect_distance_m"]),
        reselect_distance_indoor_m=float(p["reselect_distance_indoor_m"]),
    )
    # The node's subscription and client hold the shell's callbacks, and with them the shell.
    ModelMarkerNode(node, follow, str(p["pose_topic"]), float(p["scene_radius_m"]))
    node.get_logger().info(f"model markers on {topics.MODEL_MARKERS} around {p['pose_topic']}")
    spin_until_shutdown(node)
    return 0


if __name__ == "__main__":
    sys.exit(main())
