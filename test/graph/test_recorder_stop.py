"""`cityar record` stopped by SIGINT or SIGTERM while `cityar play` is mid-stream: the bag is
complete (metadata.yaml, MCAP summary) and readable, and it holds every message the recorder took
in: per topic the first n the player published, byte-identical, none missing in between, n the
count the recorder reports."""

from __future__ import annotations

import re
import signal
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from cityar_testing.bag_fixtures import write_test_bag
from cityar_testing.node_process import start_node, stop_node

pytestmark = pytest.mark.graph

TOPICS = ["/phone/imu/data_raw", "/cityar/doors"]  # 100 Hz and 5 Hz


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_stopped_recorder_leaves_a_complete_bag_of_all_it_received(
    tmp_path: Path, ros_env: dict[str, str], sig: signal.Signals
) -> None:
    source = tmp_path / "source"
    sent = write_test_bag(source, seconds=8.0, images=False)
    recorded = tmp_path / "recorded"
    mcap_file = recorded / "recorded.mcap"
    recorder = start_node(
        "cityar_tracker.cli", ros_env, "record", str(recorded), "--topics", *TOPICS
    )
    player = start_node(
        "cityar_tracker.cli", ros_env, "play", str(source), "--wait-subscribers", "20", "--quiet"
    )
    try:
        # The first flushed chunk on disk: the play is on and the recorder taking it in.
        deadline = time.monotonic() + 25.0
        while not (mcap_file.exists() and mcap_file.stat().st_size > 4000):
            assert recorder.poll() is None, stop_node(recorder)
            assert player.poll() is None, stop_node(player)
            assert time.monotonic() < deadline, "the recorder never wrote a chunk"
            time.sleep(0.05)
        time.sleep(1.5)
        assert player.poll() is None, "the play ended before the stop"
        recorder.send_signal(sig)
        out, _ = recorder.communicate(timeout=15)
        assert recorder.returncode == 0, out[-3000:]
        assert player.poll() is None, "the play ended before the recorder had stopped"
    finally:
        stop_node(player)
        stop_node(recorder)

    reported = re.search(r"wrote (\d+) messages", out)
    assert reported, out[-3000:]
    assert (recorded / "metadata.yaml").exists()
    got: dict[str, list[bytes]] = {t: [] for t in TOPICS}
    with AnyReader([recorded]) as reader:
        for conn, _, raw in reader.messages():
            got[conn.topic].append(bytes(raw))
    for topic in TOPICS:
        n = len(got[topic])
        assert 0 < n < len(sent[topic]), f"{topic}: {n} of {len(sent[topic])}: not mid-stream"
        assert got[topic] == sent[topic][:n], f"{topic}: not the first {n} published"
    total = sum(len(v) for v in got.values())
    assert total == int(reported.group(1))
    with mcap_file.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count == total
