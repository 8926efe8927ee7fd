"""`cityar record` killed with SIGKILL while `cityar play` publishes at a known rate: what it had
received up to its last flush (every second by default) is on disk, `cityar reindex` turns the
file into a complete bag that rosbags' AnyReader and `cityar play` open, and what is lost is at
most the flush interval plus slack. Also what the killed process leaves in /dev/shm."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from cityar_ros.shm_segments import dead_segments, remove_dead_segments, segments_of
from cityar_testing.bag_fixtures import write_test_bag
from cityar_testing.node_process import start_node, stop_node

pytestmark = pytest.mark.graph

TOPICS = ["/phone/imu/data_raw", "/cityar/doors"]  # 100 Hz and 5 Hz
FLUSH_INTERVAL_S = 1.0
MAX_LOST_S = 1.5  # the flush interval plus slack


def test_a_killed_recorder_loses_at_most_its_flush_interval(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    source = tmp_path / "source"
    sent = write_test_bag(source, seconds=10.0, images=False)
    recorded = tmp_path / "recorded"
    mcap_file = recorded / "recorded.mcap"
    recorder = start_node(
        "cityar_tracker.cli",
        ros_env,
        "record",
        str(recorded),
        "--topics",
        *TOPICS,
        "--flush-interval",
        str(FLUSH_INTERVAL_S),
    )
    player = start_node(
        "cityar_tracker.cli", ros_env, "play", str(source), "--wait-subscribers", "20", "--quiet"
    )
    own: set[Path] = set()
    try:
        # The first chunk with messages on disk: the play is on and the recorder flushing.
        deadline = time.monotonic() + 25.0
        while not (mcap_file.exists() and mcap_file.stat().st_size > 4000):
            assert recorder.poll() is None, stop_node(recorder)
            assert player.poll() is None, stop_node(player)
            assert time.monotonic() < deadline, "the recorder never wrote a chunk"
            time.sleep(0.05)
        time.sleep(2.5)
        own = segments_of(recorder.pid)
        killed_at_ns = time.time_ns()
        recorder.send_signal(signal.SIGKILL)
        recorder.wait(10)
        assert player.poll() is None, "the play ended before the kill"
        # The killed recorder's FastDDS segments stay, their locks gone; the running player's
        # are locked and not taken for dead.
        player_own = segments_of(player.pid)
        dead = dead_segments(min_age_s=0.0, only=own | player_own)
        left = [p for p in dead if p in own]
        assert player_own and not player_own & set(dead)
        assert own and left == sorted(own), f"the recorder's {sorted(own)}; left: {left}"
    finally:
        stop_node(player)
        stop_node(recorder)
        removed = remove_dead_segments(min_age_s=0.0, only=own)
    assert removed == left
    assert not any(p.exists() or p.with_name(p.name + "_el").exists() for p in left)
    assert not (recorded / "metadata.yaml").exists()

    cityar = [sys.executable, "-m", "cityar_tracker.cli"]
    repair = subprocess.run(
        [*cityar, "reindex", str(recorded), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert repair.returncode == 0, repair.stderr
    report = json.loads(repair.stdout)

    got: dict[str, list[bytes]] = {t: [] for t in TOPICS}
    last_ns = 0
    with AnyReader([recorded]) as reader:
        for conn, stamp_ns, raw in reader.messages():
            got[conn.topic].append(bytes(raw))
            last_ns = max(last_ns, stamp_ns)
    for topic in TOPICS:
        n = len(got[topic])
        assert n > 0 and got[topic] == sent[topic][:n], f"{topic}: not the first {n} sent"
        assert report["messages"][topic] == n
    lost_s = (killed_at_ns - last_ns) / 1e9
    print(f"\nseconds lost after SIGKILL: {lost_s:.3f} (flush interval {FLUSH_INTERVAL_S} s)")
    assert 0.0 <= lost_s <= MAX_LOST_S, f"{lost_s:.3f} s before the kill are missing"
    # Every IMU sample published up to the last one kept is there (a prefix, none skipped),
    # so everything received up to lost_s before the kill is on disk.
    assert report["message_count"] == sum(len(v) for v in got.values())

    play = subprocess.run(
        [*cityar, "play", str(recorded), "--rate", "20", "--delay", "0", "--linger", "0"],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert play.returncode == 0, play.stderr
    assert f"published {report['message_count']} messages" in play.stderr
