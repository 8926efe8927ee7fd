"""The nodes' dropped-input counts in the eval report: read from a recording's `/diagnostics`
(each node's last status: its totals), scored into ``dropped`` by node and reason, and printed
on one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

from cityar_ros.bag_typestore import project_typestore
from cityar_tracker.graph.eval_command import dropped_line
from cityar_tracker.graph.graph_scoring import (
    PoseEstimates,
    PoseTrack,
    RunData,
    read_diagnostics,
    score,
)

T0_NS = 1_700_000_000 * 10**9


def _write_diagnostics(path: Path, statuses: list[tuple[int, str, dict[str, str]]]) -> None:
    ts = project_typestore()
    Array = ts.types["diagnostic_msgs/msg/DiagnosticArray"]
    Status = ts.types["diagnostic_msgs/msg/DiagnosticStatus"]
    KeyValue = ts.types["diagnostic_msgs/msg/KeyValue"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    typ = "diagnostic_msgs/msg/DiagnosticArray"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/diagnostics", typ, typestore=ts)
        for t, name, values in statuses:
            status = Status(
                level=1,
                name=name,
                message="",
                hardware_id="cityar",
                values=[KeyValue(key=k, value=v) for k, v in values.items()],
            )
            header = Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id="")
            writer.write(conn, t, ts.serialize_cdr(Array(header=header, status=[status]), typ))


def test_the_last_status_of_each_node_gives_its_drops(tmp_path: Path) -> None:
    bag = tmp_path / "recorded"
    _write_diagnostics(
        bag,
        [
            (T0_NS, "fusion", {"dropped": "1", "dropped.non_finite": "1", "time_jumps_back": "0"}),
            (T0_NS + 1, "render", {"dropped": "0", "time_jumps_back": "0"}),
            (
                T0_NS + 10**9,
                "fusion",
                {
                    "dropped": "3",
                    "dropped.non_finite": "2",
                    "dropped.stamp_future": "1",
                    "dropped.non_finite./cityar/absolute_pose": "2",
                    "time_jumps_back": "1",
                },
            ),
        ],
    )
    dropped, jumps = read_diagnostics(bag)
    assert dropped == {"fusion": {"non_finite": 2, "stamp_future": 1}, "render": {}}
    assert jumps == {"fusion": 1, "render": 0}
    empty = PoseEstimates.empty()
    run = RunData(
        frames_ns=np.zeros(0, np.int64),
        camera=None,
        truth=None,
        absolute=empty,
        tracked=empty,
        fused=PoseTrack.from_lists([], [], []),
        dropped=dropped,
        time_jumps_back=jumps,
    )
    result = score(run)
    assert result["dropped"] == {"fusion": {"non_finite": 2, "stamp_future": 1}, "render": {}}
    assert result["time_jumps_back"] == {"fusion": 1, "render": 0}
    assert dropped_line(result["dropped"]) == "fusion 3 (non_finite 2, stamp_future 1)"
    assert dropped_line({"render": {}}) == "none"
