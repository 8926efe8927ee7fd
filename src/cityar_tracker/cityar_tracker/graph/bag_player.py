"""`cityar play`: publish a rosbag2 recording into the live graph with its original timing.

Messages go out as the raw CDR bytes stored in the bag (no deserialisation), so what a subscriber
receives is byte-identical to what was recorded. Reads rosbag2 MCAP and sqlite3 (``.db3``) bags
(rosbags' AnyReader). ``--remap FROM:=TO`` / ``--remap-file`` publish a recording's topic under
another name (``topic_remap``: a recording from another app onto the contract's topics).
``--clock [HZ]`` publishes the bag's time on `/clock` (rosgraph_msgs/Clock, best effort, depth 1,
as ``ros2 bag play --clock``): before each message its log time, between messages and before the
first and after the last at HZ (default 100); the time runs at ``--rate``. Nodes started with
``use_sim_time`` (``cityar launch --use-sim-time``) then take it as their ROS time. The topics the
graph latches (`/tf_static`, the model markers) go out latched again (reliable, transient local).
Runs as a node too (the launcher starts it as
``python -m cityar_tracker.graph.bag_player BAG [options]``).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from cityar_ros import topics
from cityar_ros.errors import RosError
from cityar_tracker.errors import TrackerError
from cityar_tracker.graph.playback_timeline import ClockSequence, PlaybackTimeline
from cityar_tracker.graph.topic_remap import (
    TopicRemap,
    add_remap_arguments,
    joined_remap_arguments,
    remap_from_arguments,
)

DEFAULT_CLOCK_HZ = 100.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "bag", type=Path, help="rosbag2 directory (metadata.yaml + .mcap or sqlite3 .db3)"
    )
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    parser.add_argument("--loop", action="store_true", help="start again at the end")
    parser.add_argument(
        "--clock",
        type=float,
        nargs="?",
        const=DEFAULT_CLOCK_HZ,
        default=None,
        metavar="HZ",
        help=f"publish the bag's time on {topics.CLOCK} at HZ (default {DEFAULT_CLOCK_HZ:g}) and "
        "before each message, for nodes with use_sim_time (off unless given, as ros2 bag play)",
    )
    parser.add_argument(
        "--topics",
        nargs="+",
        metavar="TOPIC",
        help="only these topics (each by its recorded or its remapped name)",
    )
    parser.add_argument(
        "--wait-subscribers",
        type=float,
        default=0.0,
        metavar="S",
        help="wait up to S seconds until every topic has a subscriber before starting",
    )
    parser.add_argument(
        "--delay", type=float, default=0.5, metavar="S", help="pause before the first message (s)"
    )
    parser.add_argument(
        "--linger", type=float, default=0.3, metavar="S", help="stay up S seconds after the end"
    )
    parser.add_argument(
        "--best-effort",
        action="store_true",
        help="publish best-effort (as most sensor drivers and phone apps do) instead of reliable",
    )
    add_remap_arguments(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def run(args: argparse.Namespace, ros_args: list[str] | None = None) -> int:
    if args.rate <= 0:
        print("cityar play: --rate must be > 0", file=sys.stderr)
        return 2
    if args.clock is not None and not args.clock > 0:
        print("cityar play: --clock HZ must be > 0", file=sys.stderr)
        return 2
    try:
        return _play(args, ros_args)
    except (TrackerError, RosError) as err:
        print(f"cityar play: {err}", file=sys.stderr)
        return 1


def _open_reader(path: Path):
    from rosbags.highlevel import AnyReader

    if not path.exists():
        raise TrackerError(f"no bag at {path}")
    try:
        reader = AnyReader([path])
        reader.open()
    except Exception as err:  # rosbags raises several types for unreadable bags
        raise TrackerError(f"could not read bag {path}: {err}") from None
    return reader


def _play(args: argparse.Namespace, ros_args: list[str] | None) -> int:
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    from cityar_ros.ros_env import apply_to_current_process
    from cityar_ros.ros_types import message_class

    reader = _open_reader(args.bag)
    try:
        remap = remap_from_arguments(args)
        connections = _selected(reader.connections, remap, args.topics, args.bag)
    except TrackerError:
        reader.close()
        raise
    if remap and not args.quiet:
        print(f"cityar play: remapped {remap.describe()}", file=sys.stderr)

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    apply_to_current_process()
    # Without ROS arguments rclpy would parse sys.argv, where rcl takes a ``--remap``'s
    # FROM:=TO for a (deprecated) remap rule of its own.
    rclpy.init(
        args=ros_args if ros_args is not None else sys.argv[:1],
        signal_handler_options=SignalHandlerOptions.NO,
    )
    node = rclpy.create_node("cityar_player")
    try:
        reliability = (
            ReliabilityPolicy.BEST_EFFORT if args.best_effort else ReliabilityPolicy.RELIABLE
        )
        qos = QoSProfile(depth=1000, reliability=reliability)
        # Latched as their publishers in the graph (also with --best-effort): a viewer started
        # after the play still gets them.
        latched = QoSProfile(
            depth=1000,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        # One publisher per published name; each connection (by id) publishes through its own.
        publishers: dict[str, object] = {}
        by_connection = {}
        for conn in connections:
            name = remap.published(conn.topic)
            if name not in publishers:
                publishers[name] = node.create_publisher(
                    message_class(conn.msgtype), name, latched if name in topics.LATCHED else qos
                )
            by_connection[conn.id] = publishers[name]
        clock = _ClockPublisher(node, args.clock) if args.clock is not None else None
        # Before the first message and after the last the clock stands at the bag's start and
        # at the last time sent (the sequence never goes back behind it).
        hold = _held(reader.start_time)
        _wait_for_subscribers(publishers, args.wait_subscribers, stop, clock, hold)
        if _wait_until(time.monotonic() + args.delay, stop, clock, hold):
            return 0
        n_total = 0
        while not stop.is_set():
            n_total += _play_once(
                reader, connections, by_connection, args.rate, stop, args.quiet, clock
            )
            if not args.loop:
                break
        if not args.quiet:
            print(f"\ncityar play: published {n_total} messages", file=sys.stderr)
        # Give reliable readers the time to take the last samples before the writers go.
        _wait_until(time.monotonic() + args.linger, stop, clock, hold)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        reader.close()


def _selected(connections, remap: TopicRemap, wanted: list[str] | None, bag: Path) -> list:
    """The bag's connections to play: all, or those ``wanted`` by their recorded or remapped
    name; TrackerError for a bad remap, a wanted topic the bag lacks or nothing to play."""
    remap.check(sorted({c.topic for c in connections}), bag)
    chosen = [
        c
        for c in connections
        if not wanted or c.topic in wanted or remap.published(c.topic) in wanted
    ]
    if wanted:
        names = {c.topic for c in chosen} | {remap.published(c.topic) for c in chosen}
        missing = sorted(set(wanted) - names)
        if missing:
            raise TrackerError(f"topics not in {bag}: {', '.join(missing)}")
    if not chosen:
        raise TrackerError(f"{bag} has no messages to play")
    return chosen


class _ClockPublisher:
    """`/clock` of the playback: the times its :class:`ClockSequence` says, as
    rosgraph_msgs/Clock with the QoS rclpy's and rclcpp's time sources subscribe with."""

    def __init__(self, node, hz: float) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        self._clock_type = Clock
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        self._publisher = node.create_publisher(Clock, topics.CLOCK, qos)
        self.sequence = ClockSequence(1.0 / hz)

    def send(self, bag_ns: int | None) -> None:
        if bag_ns is None:
            return
        from cityar_ros.ros_conversions import ns_to_stamp

        self._publisher.publish(self._clock_type(clock=ns_to_stamp(bag_ns)))


def _held(bag_ns: int) -> Callable[[float], int]:
    return lambda _wall_s: bag_ns


def _wait_until(
    due_wall_s: float,
    stop: threading.Event,
    clock: _ClockPublisher | None,
    bag_ns_at: Callable[[float], int],
) -> bool:
    """Wait until the monotonic time ``due_wall_s``, ticking ``clock`` (if any) with the bag
    time ``bag_ns_at`` the wall time; True when ``stop`` was set meanwhile."""
    while True:
        now = time.monotonic()
        if clock is not None:
            clock.send(clock.sequence.on_tick(bag_ns_at(now), now))
        remaining = due_wall_s - now
        if remaining <= 0:
            return stop.is_set()
        if stop.wait(remaining if clock is None else min(remaining, clock.sequence.period_s)):
            return True


def _wait_for_subscribers(
    publishers: dict,
    timeout_s: float,
    stop: threading.Event,
    clock: _ClockPublisher | None,
    bag_ns_at: Callable[[float], int],
) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not stop.is_set():
        if all(p.get_subscription_count() > 0 for p in publishers.values()):
            return
        _wait_until(min(time.monotonic() + 0.05, deadline), stop, clock, bag_ns_at)


def _play_once(
    reader,
    connections,
    by_connection,
    rate: float,
    stop: threading.Event,
    quiet: bool,
    clock: _ClockPublisher | None,
) -> int:
    timeline: PlaybackTimeline | None = None
    if clock is not None:
        clock.sequence.restart()
    duration_s = max((reader.end_time - reader.start_time) / 1e9, 1e-9)
    n = 0
    last_report = 0.0
    for conn, stamp_ns, raw in reader.messages(connections=connections):
        if timeline is None:
            timeline = PlaybackTimeline(stamp_ns, time.monotonic(), rate)
        # The ticks while waiting run up to the message's stamp, never past it: a tick late by a
        # scheduler's slice would otherwise carry /clock beyond the next message (and the bag).
        if _wait_until(
            timeline.due_wall_s(stamp_ns),
            stop,
            clock,
            lambda wall_s, t=timeline, due=stamp_ns: min(t.bag_ns_at(wall_s), due),
        ):
            break
        if clock is not None:
            clock.send(clock.sequence.on_message(stamp_ns, time.monotonic()))
        by_connection[conn.id].publish(bytes(raw))
        n += 1
        now = time.monotonic()
        if not quiet and now - last_report > 0.5:
            last_report = now
            done = (stamp_ns - reader.start_time) / 1e9
            print(
                f"\rcityar play: {done:7.2f} / {duration_s:.2f} s, {n} messages",
                end="",
                file=sys.stderr,
            )
    return n


def main(argv: list[str] | None = None) -> int:
    from cityar_ros.ros_env import command_as_node

    argv = joined_remap_arguments(sys.argv if argv is None else argv)
    return command_as_node("cityar_player", __doc__, add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
