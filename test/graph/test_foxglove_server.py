"""`cityar foxglove` in a real graph: a WebSocket client speaking the Foxglove protocol (aiohttp)
connects, sees the channels advertised with their ros2msg schemas, subscribes and reads message
frames it decodes as the ROS messages sent — the fusion node's latched /tf_static, which went out
before the client came, and a camera pose streamed by a publisher."""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import threading
from typing import Any

import pytest

from cityar_testing.node_process import start_node, stop_node

pytestmark = pytest.mark.graph

MESSAGE_DATA = 0x01  # the Foxglove WebSocket protocol's binary opcode for a message frame
POSE = "/cityar/camera_pose"
STATIC = "/tf_static"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _read_one_frame_each(port: int, wanted: set[str], timeout_s: float) -> dict[str, Any]:
    """Connect, subscribe to every wanted channel once advertised and return per topic its
    channel (as advertised) and the payload of its first message frame."""
    import aiohttp

    out: dict[str, Any] = {}
    async with aiohttp.ClientSession() as session:
        for _ in range(int(timeout_s / 0.5)):
            try:
                ws = await session.ws_connect(
                    f"ws://127.0.0.1:{port}",
                    protocols=("foxglove.sdk.v1", "foxglove.websocket.v1"),
                )
                break
            except aiohttp.ClientError:
                await asyncio.sleep(0.5)
        else:
            raise AssertionError(f"no Foxglove server on port {port}")
        async with ws:
            by_subscription: dict[int, str] = {}
            frames: dict[str, bytes] = {}
            async with asyncio.timeout(timeout_s):
                while len(frames) < len(wanted):
                    msg = await ws.receive()
                    if msg.type == aiohttp.WSMsgType.TEXT:
                        body = json.loads(msg.data)
                        if body["op"] != "advertise":
                            continue
                        subscriptions = []
                        for channel in body["channels"]:
                            if channel["topic"] in wanted and channel["topic"] not in out:
                                out[channel["topic"]] = {"channel": channel}
                                sub_id = len(by_subscription) + 1
                                by_subscription[sub_id] = channel["topic"]
                                subscriptions.append({"id": sub_id, "channelId": channel["id"]})
                        if subscriptions:
                            await ws.send_str(
                                json.dumps({"op": "subscribe", "subscriptions": subscriptions})
                            )
                    elif msg.type == aiohttp.WSMsgType.BINARY and msg.data[0] == MESSAGE_DATA:
                        sub_id, _log_time_ns = struct.unpack_from("<IQ", msg.data, 1)
                        frames.setdefault(by_subscription[sub_id], bytes(msg.data[13:]))
                    elif msg.type in (aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.ERROR):
                        raise AssertionError(f"the server closed the connection: {msg}")
    for topic, payload in frames.items():
        out[topic]["payload"] = payload
    return out


def test_a_foxglove_client_reads_latched_and_streamed_frames(ros_env: dict[str, str]) -> None:
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import deserialize_message
    from tf2_msgs.msg import TFMessage

    from cityar_testing.ros_listener import Listener

    port = _free_port()
    fusion = start_node("cityar_tracker.fusion.fusion_node", ros_env)
    server = start_node(
        "cityar_tracker.cli", ros_env, "foxglove", "--port", str(port), "--topics", STATIC, POSE
    )
    stop = threading.Event()
    try:
        with Listener(ros_env, {}) as listener:
            pose_pub = listener.node.create_publisher(PoseStamped, POSE, 10)

            def stream() -> None:
                pose = PoseStamped()
                pose.header.frame_id = "map"
                pose.pose.position.x, pose.pose.orientation.w = 12.5, 1.0
                while not stop.wait(0.1):
                    pose.header.stamp = listener.node.get_clock().now().to_msg()
                    pose_pub.publish(pose)

            publisher = threading.Thread(target=stream, daemon=True)
            publisher.start()
            try:
                got = asyncio.run(_read_one_frame_each(port, {STATIC, POSE}, 40.0))
            except (AssertionError, TimeoutError) as err:
                raise AssertionError(f"{err}\n{stop_node(server)[-3000:]}") from None
            finally:
                stop.set()
                publisher.join(timeout=2)
    finally:
        server_log = stop_node(server)
        stop_node(fusion)
    assert server.returncode == 0, server_log[-3000:]

    static = got[STATIC]["channel"]
    assert (static["encoding"], static["schemaEncoding"]) == ("cdr", "ros2msg")
    assert static["schemaName"] == "tf2_msgs/msg/TFMessage"
    assert "MSG: geometry_msgs/TransformStamped" in static["schema"]
    (tf,) = deserialize_message(got[STATIC]["payload"], TFMessage).transforms
    assert (tf.header.frame_id, tf.child_frame_id) == ("camera_optical", "phone_imu")
    pose = deserialize_message(got[POSE]["payload"], PoseStamped)
    assert pose.header.frame_id == "map" and pose.pose.position.x == 12.5
