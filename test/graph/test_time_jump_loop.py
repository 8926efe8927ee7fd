"""Time that goes backwards on purpose: `cityar play --loop` replays the first seconds of the
shipped door-approach bag again and again through the tracking graph (orientation, position,
absolute pose, fusion). Every node sees its inputs' stamps jump back, counts it on
`/diagnostics` (``time_jumps_back``) and starts over, and `/cityar/camera_pose` comes back on
every pass within ``POSE_BACK_S`` of the pass's first IMU sample."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer

from cityar_ros import topics
from cityar_ros.bag_typestore import project_typestore
from cityar_testing.ros_listener import Listener
from cityar_tracker.graph.launch_config import load_config
from cityar_tracker.graph.launcher import DEFAULT_CONFIG

pytestmark = pytest.mark.graph

BAG = Path(__file__).resolve().parents[2] / "bags" / "door_approach_lod4"
PASS_S = 6.0
PASSES = 3
# The fused pose is back this soon (s) after a pass's first IMU sample: it waits for the pass's
# first door fix, as on a fresh start (measured 3.6-4.0 s on every pass, the first included).
POSE_BACK_S = 5.5
TRACKING_NODES = ("orientation", "position", "absolute_pose", "fusion")


def _cut_bag(out: Path, seconds: float) -> list[str]:
    """The bag's sensor topics over its first ``seconds``; returns them."""
    ts = project_typestore()
    with AnyReader([BAG]) as reader, Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        kept = [c for c in reader.connections if c.topic in topics.SENSOR_INPUTS]
        conns = {c.id: w.add_connection(c.topic, c.msgtype, typestore=ts) for c in kept}
        start = reader.start_time
        for conn, log_ns, raw in reader.messages(connections=kept):
            if log_ns - start <= seconds * 1e9:
                w.write(conns[conn.id], log_ns, raw)
        return sorted({c.topic for c in kept})


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _passes(arrivals: list[float], stamps: list[int]) -> list[tuple[float, int]]:
    """(arrival s, stamp ns) of the first message of each pass: where the stamps jump back."""
    starts = [(arrivals[0], stamps[0])] if stamps else []
    for i in range(1, len(stamps)):
        if stamps[i] < stamps[i - 1] - 1_000_000_000:
            starts.append((arrivals[i], stamps[i]))
    return starts


def test_looped_bag_brings_the_pose_back_on_every_pass(
    tmp_path: Path, ros_env: dict[str, str], lod4_db: Path
) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import Imu

    bag = tmp_path / "cut"
    played = _cut_bag(bag, PASS_S)
    config: dict = {}
    for spec in load_config(DEFAULT_CONFIG):
        if spec.name in TRACKING_NODES:
            params = {
                **spec.parameters,
                **({"db": str(lod4_db)} if "db" in spec.parameters else {}),
            }
            config[spec.name] = {"launch": {"node": spec.module}, "ros__parameters": params}
    config["player"] = {
        "launch": {
            "node": "cityar_tracker.graph.bag_player",
            "args": [
                str(bag),
                "--loop",
                "--quiet",
                "--wait-subscribers",
                "60",
                "--topics",
                *played,
            ],
            "respawn": False,
        },
        "ros__parameters": {},
    }
    (tmp_path / "graph.yaml").write_text(yaml.safe_dump(config))
    log = (tmp_path / "launch.log").open("w")
    launch = subprocess.Popen(
        [sys.executable, "-m", "cityar_tracker.cli", "launch", str(tmp_path / "graph.yaml")],
        env=ros_env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    listened = {
        topics.IMU_RAW: Imu,
        topics.CAMERA_POSE: PoseStamped,
        topics.DIAGNOSTICS: DiagnosticArray,
    }
    try:
        with Listener(ros_env, listened) as listener:

            def imu_passes() -> list[tuple[float, int]]:
                msgs = list(listener.messages[topics.IMU_RAW])
                arrivals = listener.arrivals[topics.IMU_RAW][: len(msgs)]
                return _passes(arrivals, [_stamp_ns(m) for m in msgs])

            # PASSES passes, and the last one long enough for its pose to come back.
            done = listener.wait_for(
                lambda: (
                    len(imu_passes()) > PASSES
                    or (
                        len(imu_passes()) == PASSES
                        and time.monotonic() - imu_passes()[-1][0] > POSE_BACK_S + 1.0
                    )
                ),
                60.0 + PASSES * (PASS_S + 2.0),
            )
            assert done, (tmp_path / "launch.log").read_text()[-3000:]
            poses = list(listener.messages[topics.CAMERA_POSE])
            pose_arrivals = np.array(listener.arrivals[topics.CAMERA_POSE][: len(poses)])
            pose_stamps = np.array([_stamp_ns(m) for m in poses])
            diagnostics = list(listener.messages[topics.DIAGNOSTICS])
    finally:
        launch.send_signal(signal.SIGINT)
        try:
            launch.wait(timeout=15)
        except subprocess.TimeoutExpired:
            launch.kill()
            launch.wait()
        log.close()
    log_text = (tmp_path / "launch.log").read_text()
    passes = imu_passes()[:PASSES]
    assert len(passes) == PASSES, log_text[-3000:]
    # The poses of pass k: the k-th run of their stamps between two jumps back.
    pose_passes = _passes(list(pose_arrivals), list(pose_stamps))
    assert len(pose_passes) >= PASSES, f"poses in {len(pose_passes)} passes: {log_text[-3000:]}"
    back_s = [
        pose_arrival - imu_arrival
        for (imu_arrival, _), (pose_arrival, _) in zip(passes, pose_passes, strict=False)
    ]
    print(f"camera pose back after {[round(float(s), 2) for s in back_s]} s per pass")
    assert max(back_s) < POSE_BACK_S, back_s
    # A restarted pass is no slower than the fresh start.
    assert max(back_s[1:]) < back_s[0] + 1.5, back_s
    jumps: dict[str, int] = {}
    for msg in diagnostics:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            jumps[status.name] = int(values.get("time_jumps_back", "0"))
    for name in TRACKING_NODES:
        assert jumps.get(name, 0) >= PASSES - 1, (jumps, log_text[-3000:])
    assert "time jumped back" in log_text
