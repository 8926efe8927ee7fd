"""The model-marker node in a real graph with the store node: a camera pose in the LOD4 building's
room gives the room's selection as TRIANGLE_LIST markers in map (every triangle the store selects
there), latched for a viewer that joins later; a pose outside, far enough away, replaces them
with the outside selection."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from cityar_testing.node_process import start_node, stop_node

pytestmark = pytest.mark.graph

IN_ROOM_MODEL_M = (458880.0, 5438352.5, 113.6)
OUTSIDE_MAP_M = (25.0, 9.5, 1.6)  # east of the building's footprint (x 7..17, y 7..12 in map)


def _triangles(markers) -> int:
    return sum(len(m.points) // 3 for m in markers.markers[1:])


def test_markers_follow_the_selection_and_are_latched(
    lod4_db: Path, ros_env: dict[str, str]
) -> None:
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from visualization_msgs.msg import Marker, MarkerArray

    from cityar_store.city_store import open_store
    from cityar_testing.ros_listener import Listener

    with open_store(lod4_db) as store:
        in_room_map_m = store.to_map(IN_ROOM_MODEL_M)
        room = store.select(IN_ROOM_MODEL_M)
        outside = store.select(OUTSIDE_MAP_M, in_map_frame=True)
    assert room.case == "in_room" and outside.case == "outside"
    assert room.triangle_count != outside.triangle_count

    latched = QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
    topic = "/cityar/model/markers"
    store_node = start_node(
        "cityar_store.store_node", ros_env, "--ros-args", "-p", f"db:={lod4_db}"
    )
    marker_node = start_node("cityar_render.model_marker_node", ros_env)
    try:
        with Listener(ros_env, {topic: MarkerArray}, qos=latched) as listener:
            pose_pub = listener.node.create_publisher(PoseStamped, "/cityar/camera_pose", 10)

            def send_until(position_map_m, count: int) -> bool:
                deadline = time.monotonic() + 40.0
                while time.monotonic() < deadline:
                    pose = PoseStamped()
                    pose.header.frame_id = "map"
                    pose.header.stamp.sec = 1_700_000_000
                    pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (
                        float(c) for c in position_map_m
                    )
                    pose.pose.orientation.w = 1.0
                    pose_pub.publish(pose)
                    if listener.wait_for(lambda: listener.count(topic) >= count, 0.2):
                        return True
                return False

            assert send_until(in_room_map_m, 1), stop_node(marker_node)[-3000:]
            first = listener.messages[topic][0]
            assert first.markers[0].action == Marker.DELETEALL
            assert {m.type for m in first.markers[1:]} == {Marker.TRIANGLE_LIST}
            assert {m.header.frame_id for m in first.markers} == {"map"}
            assert _triangles(first) == room.triangle_count
            points = np.array([[p.x, p.y, p.z] for m in first.markers[1:] for p in m.points])
            expected = np.concatenate([b.vertices_map_m for b in room.batches])
            np.testing.assert_allclose(
                np.sort(points, axis=0), np.sort(expected, axis=0), atol=1e-4
            )
            assert send_until(OUTSIDE_MAP_M, 2), stop_node(marker_node)[-3000:]
            assert _triangles(listener.messages[topic][1]) == outside.triangle_count
        # A viewer joining now gets the current selection only.
        with Listener(ros_env, {topic: MarkerArray}, qos=latched) as late:
            assert late.wait_for(lambda: late.count(topic) > 0, 20.0)
            time.sleep(0.3)
            assert [_triangles(m) for m in late.messages[topic]] == [outside.triangle_count]
    finally:
        stop_node(marker_node)
        stop_node(store_node)
