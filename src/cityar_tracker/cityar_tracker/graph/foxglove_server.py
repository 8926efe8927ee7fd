"""`cityar foxglove`: a live Foxglove WebSocket view of the running graph (foxglove-sdk).

Forwards the graph's topics for a viewer — by default `/tf`, `/tf_static`, the model markers, the
augmented and the camera frames (JPEG), CameraInfo and the camera pose — to the Foxglove app as
they arrive: each message's raw CDR (no deserialisation) on a channel with message encoding
``cdr`` and its ``ros2msg`` schema (the definitions rosbags' typestore holds, as an MCAP
recording embeds them), so the app decodes them as it does a ROS 2 connection or a recording.
Topics are subscribed once a publisher appears, with its reliability; the latched ones
(`topics.LATCHED`) transient local, their last message sent again to each client that
subscribes (a client connecting after it went out still gets the static frames and the model).
Open ``ws://HOST:PORT`` in Foxglove (*Open connection* → *Foxglove WebSocket*). Runs as a node too
(``python -m cityar_tracker.graph.foxglove_server``); SIGINT / SIGTERM stop it.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

from cityar_ros import topics
from cityar_ros.errors import RosError
from cityar_tracker.errors import TrackerError

DEFAULT_PORT = 8765
DEFAULT_TOPICS = (
    topics.TF,
    topics.TF_STATIC,
    topics.MODEL_MARKERS,
    topics.OVERLAY_IMAGE_COMPRESSED,
    topics.CAMERA_IMAGE_COMPRESSED,
    topics.CAMERA_INFO,
    topics.CAMERA_POSE,
)
# The contract's types of the viewer's topics: their channels are made before the server starts
# (foxglove-sdk 0.30 can miss a client's subscription to a channel advertised while it is
# connected: "subscribe to unknown channel"); a topic of another type gets its channel when seen.
KNOWN_TYPES = {
    topics.TF: "tf2_msgs/msg/TFMessage",
    topics.TF_STATIC: "tf2_msgs/msg/TFMessage",
    topics.MODEL_MARKERS: "visualization_msgs/msg/MarkerArray",
    topics.OVERLAY_IMAGE_COMPRESSED: "sensor_msgs/msg/CompressedImage",
    topics.CAMERA_IMAGE_COMPRESSED: "sensor_msgs/msg/CompressedImage",
    topics.CAMERA_INFO: "sensor_msgs/msg/CameraInfo",
    topics.CAMERA_POSE: "geometry_msgs/msg/PoseStamped",
}
# How often new publishers are looked for and latched messages re-sent to new subscribers (s).
SCAN_PERIOD_S = 0.25


def ros2msg_schema(type_name: str) -> bytes:
    """The ``ros2msg`` schema of ``type_name`` (``pkg/msg/Name``): its definition, then each
    type it uses after a ``MSG: pkg/Name`` separator, as MCAP and Foxglove read them.
    TrackerError for a type the project's typestore does not know."""
    from cityar_ros.bag_typestore import project_typestore

    typestore = project_typestore()
    if type_name not in typestore.fielddefs:
        raise TrackerError(f"cannot forward type {type_name}: unknown to the bag typestore")
    text, _ = typestore.generate_msgdef(type_name, ros_version=2)
    return text.encode()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (127.0.0.1)")
    parser.add_argument(
        "--port", type=int, default=DEFAULT_PORT, help=f"port (default {DEFAULT_PORT})"
    )
    parser.add_argument(
        "--topics",
        nargs="+",
        metavar="TOPIC",
        default=list(DEFAULT_TOPICS),
        help="the topics to forward (default: the viewer's set)",
    )


def run(args: argparse.Namespace, ros_args: list[str] | None = None) -> int:
    if not 0 <= args.port <= 65535:
        print(f"cityar foxglove: --port {args.port} is no TCP port", file=sys.stderr)
        return 2
    try:
        return _serve(args, ros_args)
    except (TrackerError, RosError) as err:
        print(f"cityar foxglove: {err}", file=sys.stderr)
        return 1


class _Latched:
    """The last message of each latched topic, and which topics a client subscribed to since
    they were last sent (the server's listener runs on the server's thread)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.last: dict[str, bytes] = {}
        self._wanted: set[str] = set()

    def keep(self, topic: str, raw: bytes) -> None:
        with self._lock:
            self.last[topic] = raw

    def on_subscribe(self, _client, channel) -> None:
        with self._lock:
            self._wanted.add(channel.topic)

    def on_unsubscribe(self, _client, _channel) -> None:
        return None

    def take_wanted(self) -> list[tuple[str, bytes]]:
        with self._lock:
            wanted, self._wanted = self._wanted, set()
            return [(t, self.last[t]) for t in sorted(wanted) if t in self.last]


def _serve(args: argparse.Namespace, ros_args: list[str] | None) -> int:
    import foxglove
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from cityar_ros.adaptive_subscription import qos_matching
    from cityar_ros.ros_env import apply_to_current_process
    from cityar_ros.ros_types import message_class

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    latched = _Latched()
    channels: dict[str, foxglove.Channel] = {}
    subscribed: set[str] = set()

    def open_channel(topic: str, type_name: str) -> None:
        schema = foxglove.Schema(name=type_name, encoding="ros2msg", data=ros2msg_schema(type_name))
        channels[topic] = foxglove.Channel(topic, schema=schema, message_encoding="cdr")

    # Before the server: a client's first advertisement then holds them all.
    for topic in args.topics:
        if topic in KNOWN_TYPES:
            open_channel(topic, KNOWN_TYPES[topic])
    try:
        server = foxglove.start_server(
            name="cityar", host=args.host, port=args.port, server_listener=latched
        )
    except Exception as err:  # the SDK raises its own types for a port in use, a bad host
        raise TrackerError(f"cannot serve on {args.host}:{args.port}: {err}") from None
    apply_to_current_process()
    rclpy.init(args=ros_args, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("cityar_foxglove")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print(
        f"cityar foxglove: serving ws://{args.host}:{server.port} ({', '.join(args.topics)})",
        file=sys.stderr,
        flush=True,
    )

    def forward(topic: str, raw: bytes) -> None:
        if topic in topics.LATCHED:
            latched.keep(topic, raw)
        channels[topic].log(raw, log_time=time.time_ns())

    def subscribe_new() -> None:
        for topic, types in node.get_topic_names_and_types():
            if topic in subscribed or topic not in args.topics:
                continue
            if topic not in channels:
                open_channel(topic, types[0])
            elif channels[topic].schema_name() != types[0]:
                print(
                    f"cityar foxglove: {topic} is {types[0]}, not {channels[topic].schema_name()}: "
                    "not forwarded",
                    file=sys.stderr,
                    flush=True,
                )
                subscribed.add(topic)
                continue
            infos = node.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            qos = qos_matching(infos, depth=100)
            node.create_subscription(
                message_class(types[0]),
                topic,
                lambda raw, t=topic: forward(t, raw),
                qos,
                raw=True,
            )
            subscribed.add(topic)
            print(f"cityar foxglove: forwarding {topic} [{types[0]}]", file=sys.stderr, flush=True)

    last_scan = 0.0
    try:
        while not stop.is_set():
            now = time.monotonic()
            if now - last_scan >= SCAN_PERIOD_S:
                last_scan = now
                if len(subscribed) < len(args.topics):
                    subscribe_new()
                for topic, raw in latched.take_wanted():
                    channels[topic].log(raw, log_time=time.time_ns())
            executor.spin_once(timeout_sec=0.05)
    finally:
        server.stop()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def main(argv: list[str] | None = None) -> int:
    from cityar_ros.ros_env import command_as_node

    return command_as_node("cityar_foxglove", __doc__, add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
