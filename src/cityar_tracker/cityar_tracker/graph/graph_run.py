"""Run the CityAR graph on a recorded bag and record what it publishes (for `cityar eval` and
`cityar demo`): the launcher starts the graph of ``graph/graph.yaml`` plus a bag player (required:
when it ends, everything stops) and a recorder of the graph's outputs."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

from cityar_ros import topics
from cityar_ros.ros_env import node_env
from cityar_tracker.errors import TrackerError
from cityar_tracker.graph.launch_config import NodeSpec, load_config
from cityar_tracker.graph.launcher import DEFAULT_CONFIG, Launcher

# The graph's outputs, plus the inputs whose arrival times the latencies are measured from.
OUTPUT_TOPICS = (
    topics.IMU_RAW,
    topics.CAMERA_IMAGE_COMPRESSED,
    topics.ABSOLUTE_POSE,
    topics.TRACKED_POSE,
    topics.CAMERA_POSE,
    topics.CAMERA_POSE_WITH_COVARIANCE,
    topics.DOORS,
    topics.ORIENTATION,
    topics.POSITION,
)


def phone_topics(bag: Path) -> list[str]:
    """The sensor topics of a bag (what the graph consumes; truth topics are never played)."""
    from cityar_tracker.graph.graph_scoring import open_bag

    with open_bag(bag) as reader:
        found = sorted(
            {c.topic for c in reader.connections if c.topic.startswith(topics.PHONE_PREFIX)}
        )
    if not found:
        raise TrackerError(f"{bag} has no /phone/* topics to play")
    return found


def graph_specs(
    bag: Path,
    db: Path,
    recorded: Path,
    rrd_path: Path | None,
    rate: float,
    max_fixes: int = 0,
    edge_tracking: bool = True,
) -> list[NodeSpec]:
    """The graph's nodes with ``db`` set, the renderer only when an .rrd is wanted, the absolute
    pose limited to ``max_fixes`` automatic door fixes (0: no limit) and tracking the model's
    edges between them unless ``edge_tracking`` is off, plus the player and the recorder."""
    specs = []
    for spec in load_config(DEFAULT_CONFIG):
        if spec.name == "render" and rrd_path is None:
            continue
        params = dict(spec.parameters)
        if "db" in params:
            params["db"] = str(db)
        if spec.name == "render" and rrd_path is not None:
            params["rrd_path"] = str(rrd_path)
        if spec.name == "absolute_pose":
            if max_fixes:
                params["max_fixes"] = max_fixes
            if not edge_tracking:
                params["edge_tracking"] = False
        specs.append(replace(spec, parameters=params))
    specs.append(
        NodeSpec(
            name="recorder",
            module="cityar_tracker.graph.bag_recorder",
            args=(str(recorded), "--quiet", "--topics", *OUTPUT_TOPICS),
            respawn=False,
        )
    )
    specs.append(
        NodeSpec(
            name="player",
            module="cityar_tracker.graph.bag_player",
            args=(
                str(bag),
                "--quiet",
                "--rate",
                str(rate),
                "--wait-subscribers",
                "60",
                "--delay",
                "2",
                "--linger",
                "3",
                "--topics",
                *phone_topics(bag),
            ),
            respawn=False,
            required=True,
        )
    )
    return specs


def run_graph_on_bag(
    bag: Path,
    db: Path,
    recorded: Path,
    rrd_path: Path | None = None,
    rate: float = 1.0,
    domain_id: int | None = None,
    log=sys.stderr,
    max_fixes: int = 0,
    edge_tracking: bool = True,
) -> int:
    """Play ``bag`` through the graph; the outputs land in the rosbag2 directory ``recorded``.
    Returns the launcher's exit code; raises TrackerError when SIGINT or SIGTERM stopped it
    (the graph is stopped first)."""
    if recorded.exists():
        raise TrackerError(f"{recorded} exists; remove it or choose another output directory")
    specs = graph_specs(bag, db, recorded, rrd_path, rate, max_fixes, edge_tracking)
    env = node_env(domain_id=domain_id, localhost_only=True)
    launcher = Launcher(specs, env, log=log)
    code = launcher.run()
    if launcher.interrupted_by:
        raise TrackerError(f"stopped by {launcher.interrupted_by}: the run is incomplete")
    return code
