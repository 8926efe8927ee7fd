"""Run the CityAR graph on a recorded bag and record what it publishes (for `cityar eval` and
`cityar demo`): the launcher starts the graph of ``graph/graph.yaml`` plus a bag player (required:
when it ends, everything stops) and a recorder of the graph's outputs. The player plays only the
bag's topics the graph reads, under their contract names (``topic_remap``: a recording whose
topics are named otherwise is played remapped)."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

from cityar_ros import topics
from cityar_ros.ros_env import node_env
from cityar_tracker.errors import TrackerError
from cityar_tracker.graph.launch_config import NodeSpec, load_config, with_store_lod
from cityar_tracker.graph.launcher import DEFAULT_CONFIG, Launcher
from cityar_tracker.graph.topic_remap import TopicRemap

# The sensor topics the graph reads (what a bag player or the bridge feeds it).
GRAPH_INPUTS = topics.SENSOR_INPUTS
# What a recording may be remapped onto for `cityar eval` / `cityar demo`: the graph's inputs and
# the truth the scoring reads.
REMAP_TARGETS = (*GRAPH_INPUTS, topics.TRUTH_CAMERA_POSE)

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
    # Every node's dropped-input counts, for the report.
    topics.DIAGNOSTICS,
)


def bag_topics(bag: Path) -> list[str]:
    """Every topic of a bag, sorted."""
    from cityar_tracker.graph.graph_scoring import open_bag

    with open_bag(bag) as reader:
        return sorted({c.topic for c in reader.connections})


def check_remap(remap: TopicRemap, present: list[str], bag: Path) -> None:
    """TrackerError when ``remap`` does not fit the bag (``present``: its topics) or maps a topic
    onto one the graph and the scoring do not read."""
    remap.check(present, bag)
    for source, target in remap.rules.items():
        if target not in REMAP_TARGETS:
            raise TrackerError(
                f"--remap {source}:={target}: the graph does not read {target} (it reads "
                f"{', '.join(GRAPH_INPUTS)}; the scoring {topics.TRUTH_CAMERA_POSE})"
            )


def phone_topics(bag: Path, remap: TopicRemap | None = None) -> list[str]:
    """The bag's topics (as recorded) that the graph reads once remapped; truth topics and the
    topics no node reads are never played (a player waits for every topic's subscriber)."""
    remap = remap or TopicRemap()
    present = bag_topics(bag)
    check_remap(remap, present, bag)
    found = [t for t in present if remap.published(t) in GRAPH_INPUTS]
    if not found:
        raise TrackerError(
            f"{bag} has none of the topics the graph reads ({', '.join(GRAPH_INPUTS)}); its "
            f"topics: {', '.join(present) or 'none'}. Name them with --remap FROM:=TO"
        )
    return found


def graph_specs(
    bag: Path,
    db: Path,
    recorded: Path,
    rrd_path: Path | None,
    rate: float,
    max_fixes: int = 0,
    edge_tracking: bool = True,
    remap: TopicRemap | None = None,
    max_lod: int | None = None,
) -> list[NodeSpec]:
    """The graph's nodes with ``db`` set, the renderer only when an .rrd is wanted, the absolute
    pose limited to ``max_fixes`` automatic door fixes (0: no limit) and tracking the model's
    edges between them unless ``edge_tracking`` is off, the store drawing each object at its
    highest LOD up to ``max_lod`` (None: its highest), plus the player (publishing the bag's
    topics as ``remap`` names them) and the recorder."""
    remap = remap or TopicRemap()
    played = phone_topics(bag, remap)
    # Rules for topics the graph does not read (the truth's) stay off the player.
    player_remap = TopicRemap({s: t for s, t in remap.rules.items() if s in played})
    specs = []
    for spec in with_store_lod(load_config(DEFAULT_CONFIG), max_lod):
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
                *player_remap.as_arguments(),
                "--topics",
                *played,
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
    remap: TopicRemap | None = None,
    max_lod: int | None = None,
) -> int:
    """Play ``bag`` through the graph (its topics renamed by ``remap``, the store's LOD choice
    ``max_lod``); the outputs land in the
    rosbag2 directory ``recorded``.
    Returns the launcher's exit code; raises TrackerError when SIGINT or SIGTERM stopped it
    (the graph is stopped first)."""
    if recorded.exists():
        raise TrackerError(f"{recorded} exists; remove it or choose another output directory")
    specs = graph_specs(bag, db, recorded, rrd_path, rate, max_fixes, edge_tracking, remap, max_lod)
    env = node_env(domain_id=domain_id, localhost_only=True)
    launcher = Launcher(specs, env, log=log)
    code = launcher.run()
    if launcher.interrupted_by:
        raise TrackerError(f"stopped by {launcher.interrupted_by}: the run is incomplete")
    return code
