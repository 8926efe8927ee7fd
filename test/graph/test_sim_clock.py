"""`cityar play --clock` in a real graph: a listener on sim time (``use_sim_time``) sees /clock
follow the bag's stamps, standing before the play and holding the last stamp after it; ``--rate 2``
halves the wall time of a known bag and the recorded gaps between messages are kept; a node
started with ``use_sim_time`` keeps its wall-clock timers (the orientation node flushes the last
samples of a clocked bag)."""

from __future__ import annotations

import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cityar_testing.bag_fixtures import START_NS, write_test_bag
from cityar_testing.node_process import start_node, stop_node

pytestmark = pytest.mark.graph

IMU = "/phone/imu/data_raw"
DOORS = "/cityar/doors"
BAG_S = 2.0
IMU_PERIOD_NS = 10_000_000


def _play(bag: Path, env: dict[str, str], *extra: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "cityar_tracker.cli", "play", str(bag), "--quiet", *extra],
        env=env,
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert done.returncode == 0, done.stderr[-3000:]


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def test_a_sim_time_listener_follows_the_bags_clock(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    from sensor_msgs.msg import Imu

    from cityar_testing.ros_listener import Listener

    bag = tmp_path / "bag"
    write_test_bag(bag, seconds=BAG_S, images=False)
    last_stamp_ns = START_NS + int(BAG_S * 100 - 1) * IMU_PERIOD_NS
    clock_at_receipt: list[tuple[int, int]] = []  # (sim now, the sample's stamp), ns

    def on_message(_topic: str, msg) -> None:
        clock_at_receipt.append((listener.node.get_clock().now().nanoseconds, _stamp_ns(msg)))

    with Listener(ros_env, {IMU: Imu}, on_message=on_message, use_sim_time=True) as listener:
        assert listener.node.get_clock().now().nanoseconds == 0  # no /clock yet
        _play(bag, ros_env, "--clock", "--wait-subscribers", "20", "--linger", "1.0")
        assert listener.wait_for(lambda: listener.count(IMU) == int(BAG_S * 100), 10.0)
        after_ns = listener.node.get_clock().now().nanoseconds

    now_ns = np.array([c for c, _ in clock_at_receipt])
    stamps_ns = np.array([s for _, s in clock_at_receipt])
    assert np.all(np.diff(now_ns) >= 0), "sim time went backwards"
    assert now_ns.min() >= START_NS and now_ns.max() <= last_stamp_ns
    lag_ms = np.abs(now_ns - stamps_ns) / 1e6
    print(
        f"\n|sim now - stamp| at receipt: median {np.median(lag_ms):.1f} ms, "
        f"p95 {np.percentile(lag_ms, 95):.1f} ms, max {lag_ms.max():.1f} ms"
    )
    # /clock and the samples are separate topics: a sample may come a tick before its time.
    assert np.percentile(lag_ms, 95) < 50.0
    assert lag_ms.max() < 250.0
    # After the last message the clock holds its stamp (ticks during --linger).
    assert after_ns == last_stamp_ns


def test_rate_two_halves_the_wall_time_and_the_gaps_are_kept(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    from sensor_msgs.msg import Imu

    from cityar_msgs.msg import DoorDetections
    from cityar_testing.ros_listener import Listener

    bag = tmp_path / "bag"
    write_test_bag(bag, seconds=BAG_S, images=False)
    spans: dict[float, float] = {}
    for rate in (1.0, 2.0):
        with Listener(ros_env, {IMU: Imu, DOORS: DoorDetections}) as listener:
            _play(bag, ros_env, "--rate", str(rate), "--wait-subscribers", "20", "--clock")
            assert listener.wait_for(lambda: listener.count(IMU) == int(BAG_S * 100), 10.0)
            arrivals = {t: np.array(listener.arrivals[t]) for t in (IMU, DOORS)}
            stamps = {
                t: np.array([_stamp_ns(m) for m in listener.messages[t]]) for t in (IMU, DOORS)
            }
        imu_wall_s = arrivals[IMU] - arrivals[IMU][0]
        imu_bag_s = (stamps[IMU] - stamps[IMU][0]) / 1e9 / rate
        spans[rate] = float(imu_wall_s[-1])
        # Original timing: each sample arrives when its recorded offset (divided by the rate)
        # says, and the 5 Hz detections keep their 200 ms gaps (divided by the rate).
        offset_ms = np.abs(imu_wall_s - imu_bag_s) * 1e3
        door_gaps_ms = np.diff(arrivals[DOORS]) * 1e3
        print(
            f"\nrate {rate:g}: IMU span {spans[rate]:.3f} s (bag {imu_bag_s[-1]:.3f} s), "
            f"offset from the bag's timing median {np.median(offset_ms):.1f} ms, "
            f"p95 {np.percentile(offset_ms, 95):.1f} ms; door gaps "
            f"{statistics.median(door_gaps_ms):.1f} ms median"
        )
        assert spans[rate] == pytest.approx(imu_bag_s[-1], rel=0.1)
        assert np.percentile(offset_ms, 95) < 50.0
        assert statistics.median(door_gaps_ms) == pytest.approx(200.0 / rate, rel=0.1)
    assert spans[1.0] / spans[2.0] == pytest.approx(2.0, rel=0.1)


def _imu(stamp_ns: int):
    from sensor_msgs.msg import Imu

    msg = Imu()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    msg.header.frame_id = "phone_imu"
    msg.orientation.w = 1.0
    msg.linear_acceleration.z = 9.81
    return msg


def test_a_node_on_sim_time_keeps_its_wall_clock_timers(ros_env: dict[str, str]) -> None:
    """The fusion node on sim time with /clock standing still (no player yet, or one that
    ended): after a burst it has fallen behind on, its catch-up timer still sends the newest
    sample's pose (a timer on the ROS clock would never fire)."""
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu

    from cityar_testing.ros_listener import Listener

    node = start_node(
        "cityar_tracker.fusion.fusion_node", ros_env, "--ros-args", "-p", "use_sim_time:=true"
    )
    pose = "/cityar/camera_pose"
    try:
        with Listener(ros_env, {pose: PoseStamped}) as listener:
            qos = QoSProfile(depth=4000, reliability=ReliabilityPolicy.RELIABLE)
            imu_pub = listener.node.create_publisher(Imu, "/cityar/imu/data", qos)
            anchor_pub = listener.node.create_publisher(
                PoseWithCovarianceStamped, "/cityar/absolute_pose", qos
            )
            assert listener.wait_for(
                lambda: imu_pub.get_subscription_count() and anchor_pub.get_subscription_count(),
                30.0,
            ), stop_node(node)
            stamp = START_NS
            # Orientation, then an anchor inside it, until the first pose comes out (the first
            # best-effort samples may go before the node's subscription has matched).
            while not listener.count(pose) and stamp < START_NS + 2000 * IMU_PERIOD_NS:
                for _ in range(20):
                    imu_pub.publish(_imu(stamp))
                    stamp += IMU_PERIOD_NS
                anchor = PoseWithCovarianceStamped()
                anchor.header.stamp.sec, anchor.header.stamp.nanosec = divmod(
                    stamp - 10 * IMU_PERIOD_NS, 10**9
                )
                anchor.header.frame_id = "map"
                anchor.pose.pose.orientation.w = 1.0
                anchor.pose.covariance = (np.eye(6) * 1e-4).ravel().tolist()
                anchor_pub.publish(anchor)
                listener.wait_for(lambda: listener.count(pose) > 0, 0.1)
            assert listener.count(pose), stop_node(node)
            burst = [stamp + i * IMU_PERIOD_NS for i in range(3000)]
            for s in burst:
                imu_pub.publish(_imu(s))
            assert listener.wait_for(
                lambda: _stamp_ns(listener.messages[pose][-1]) == burst[-1], 20.0
            ), stop_node(node)[-3000:]
    finally:
        stop_node(node)
