"""`cityar record`: write live topics into a rosbag2 MCAP directory.

Messages are taken as raw CDR (no deserialisation) and written as received. Ctrl-C / SIGTERM stops
taking new messages, drains what DDS has already delivered, and closes the bag, so the bag is
complete and readable and nothing received is lost.

A recorder that is killed (SIGKILL, a crash, the machine's OOM killer) cannot close the bag: the
MCAP file then lacks its summary and the directory its ``metadata.yaml``. So that what it received
is on disk all the same, the open MCAP chunk is closed and the file flushed to the OS every
``--flush-interval`` seconds (default 1): the file's bytes up to the last flush are complete
records, and ``cityar reindex OUT`` (``bag_repair``) turns them into a complete bag.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path

from cityar_ros.errors import RosError
from cityar_tracker.errors import TrackerError

# Seconds between chunk flushes: what a killed recorder loses at most (plus DDS's own queues).
DEFAULT_FLUSH_INTERVAL_S = 1.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", type=Path, help="rosbag2 directory to create (must not exist)")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC", help="topics to record")
    parser.add_argument("--all", action="store_true", help="record every topic that appears")
    parser.add_argument(
        "--duration", type=float, default=0.0, metavar="S", help="stop after S seconds (0: never)"
    )
    parser.add_argument(
        "--flush-interval",
        type=float,
        default=DEFAULT_FLUSH_INTERVAL_S,
        metavar="S",
        help="close the MCAP chunk and flush the file every S seconds, so a killed recorder "
        "loses at most about S seconds (`cityar reindex OUT` repairs its bag); 0: only when a "
        f"chunk reaches 1 MiB (default {DEFAULT_FLUSH_INTERVAL_S:g})",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def run(args: argparse.Namespace, ros_args: list[str] | None = None) -> int:
    if not args.topics and not args.all:
        print("cityar record: give --topics TOPIC… or --all", file=sys.stderr)
        return 2
    if args.out.exists():
        print(f"cityar record: {args.out} exists; choose a new directory", file=sys.stderr)
        return 2
    if not args.flush_interval >= 0:
        print("cityar record: --flush-interval must be >= 0", file=sys.stderr)
        return 2
    try:
        return _record(args, ros_args)
    except (TrackerError, RosError) as err:
        print(f"cityar record: {err}", file=sys.stderr)
        return 1


class BagSink:
    """The rosbags writer and its connections, one per topic (ROS-free: the recorder's core).

    rosbags' MCAP writer keeps the chunk it fills in memory until it holds 1 MiB (many seconds of
    IMU samples) and writes the summary only at ``close``. ``flush`` closes the open chunk early
    and hands the file's bytes to the OS, so a process killed after it leaves complete records up
    to there (``bag_repair`` reads them back); the page cache keeps them through a process kill,
    not through a power loss (no fsync).
    """

    def __init__(self, path: Path) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.storage_mcap import McapWriter

        from cityar_ros.bag_typestore import project_typestore

        self._typestore = project_typestore()
        self._writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        # rosbags' (pinned in constraints.txt) MCAP writer: its open chunk is closed early by flush.
        storage = self._writer.storage
        self._mcap = (
            storage
            if isinstance(storage, McapWriter) and callable(getattr(storage, "close_chunk", None))
            else None
        )
        if self._mcap is None:
            print(
                "cityar record: this rosbags version's MCAP writer cannot be flushed early; "
                "a killed recorder loses its last chunk (up to 1 MiB)",
                file=sys.stderr,
            )

    def add_topic(self, topic: str, type_name: str) -> None:
        if type_name not in self._typestore.fielddefs:
            raise TrackerError(
                f"cannot record {topic}: type {type_name} is unknown to the bag typestore"
            )
        self._connections[topic] = self._writer.add_connection(
            topic, type_name, typestore=self._typestore
        )
        self.counts[topic] = 0

    def write(self, topic: str, stamp_ns: int, raw: bytes) -> None:
        self._writer.write(self._connections[topic], stamp_ns, raw)
        self.counts[topic] += 1

    def flush(self) -> None:
        """Write the messages taken since the last flush as one complete MCAP chunk (with its
        message indexes) and flush the file (only the flush when no message came since)."""
        mcap = self._mcap
        if mcap is None or self._writer.storage is None:
            return
        if mcap.chunk.msgs:
            mcap.close_chunk()
        mcap.bio.flush()

    def close(self) -> None:
        self._writer.close()


def _record(args: argparse.Namespace, ros_args: list[str] | None) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from cityar_ros.adaptive_subscription import qos_matching
    from cityar_ros.ros_env import apply_to_current_process
    from cityar_ros.ros_types import message_class

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    apply_to_current_process()
    rclpy.init(args=ros_args, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("cityar_recorder")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    sink = BagSink(args.out)
    wanted = set(args.topics or [])
    subscribed: set[str] = set()

    def subscribe_new() -> None:
        for topic, types in node.get_topic_names_and_types():
            if topic in subscribed or (wanted and topic not in wanted):
                continue
            if not wanted and topic in ("/rosout", "/parameter_events"):
                continue
            # A reliable reader does not match a best-effort writer: follow the publishers' QoS.
            infos = node.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            # Latched topics (/tf_static, the model markers) are taken transient local, so a
            # recorder started later gets what was sent before, as rosbag2's recorder does.
            qos = qos_matching(infos, depth=1000)
            sink.add_topic(topic, types[0])
            node.create_subscription(
                message_class(types[0]),
                topic,
                lambda raw, t=topic: sink.write(t, node.get_clock().now().nanoseconds, raw),
                qos,
                raw=True,
            )
            subscribed.add(topic)
            if not args.quiet:
                print(f"cityar record: recording {topic} [{types[0]}]", file=sys.stderr)

    started = time.monotonic()
    last_scan = 0.0
    last_flush = started
    try:
        while not stop.is_set():
            now = time.monotonic()
            if now - last_scan > 0.25 and (not wanted or subscribed != wanted):
                subscribe_new()
                last_scan = now
            if args.flush_interval and now - last_flush >= args.flush_interval:
                sink.flush()
                last_flush = now
            executor.spin_once(timeout_sec=0.05)
            if args.duration and now - started >= args.duration:
                break
        # Drain what DDS already delivered to our readers before closing.
        drain_until = time.monotonic() + 0.5
        while time.monotonic() < drain_until:
            executor.spin_once(timeout_sec=0.02)
    finally:
        sink.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    total = sum(sink.counts.values())
    if not args.quiet:
        print(f"cityar record: wrote {total} messages to {args.out}", file=sys.stderr)
    if wanted - subscribed:
        print(f"cityar record: never saw {', '.join(sorted(wanted - subscribed))}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    from cityar_ros.ros_env import command_as_node

    return command_as_node("cityar_recorder", __doc__, add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
