"""`cityar eval BAG --db DB --json`: run the graph on a recording and score it.

Any rosbag2 recording (MCAP or sqlite3) with the graph's sensor topics — named as the contract
names them, or remapped onto them with ``--remap FROM:=TO`` / ``--remap-file`` — is played
through the graph. What needs no truth is always measured (the absolute-pose fixes: count, rate,
the corners' reprojection residual, their σ; tracked poses; the share of camera frames with a
fused pose and, with ``--rrd``, augmented; latencies; inputs lost on the way). A simulated bag's
``/ground_truth/camera_pose`` adds the errors: absolute pose, fused pose, overlay reprojection of
the model's door corners. Without it the errors are null and ``not_scored`` says why."""

from __future__ import annotations

import argparse
import json
import shutil
import signal
import sys
import tempfile
from pathlib import Path

from cityar_ros import topics
from cityar_store import lod_choice
from cityar_tracker.errors import TrackerError
from cityar_tracker.graph.topic_remap import TopicRemap, add_remap_arguments, remap_from_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "bag",
        type=Path,
        help="rosbag2 recording (MCAP or sqlite3) with the graph's /phone/* sensor topics (or "
        "others, with --remap); a simulated bag's /ground_truth/camera_pose adds the errors",
    )
    parser.add_argument(
        "--db", type=Path, required=True, help="the city database of the bag's model"
    )
    parser.add_argument("--json", action="store_true", help="print the scores as one JSON object")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    parser.add_argument("--keep", type=Path, help="keep the recorded outputs in this directory")
    parser.add_argument(
        "--rrd",
        type=Path,
        help="also run the renderer, logging to this .rrd file (and score the augmented frames)",
    )
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID for the graph")
    parser.add_argument(
        "--fixes",
        type=int,
        default=0,
        help="stop the automatic door fixes after this many, so the fused pose tracks on the "
        "IMU and the model's edges from there (default 0: no limit)",
    )
    parser.add_argument(
        "--no-tracking",
        action="store_true",
        help="no model-edge tracking between door fixes: the IMU alone carries the pose",
    )
    add_lod_argument(parser)
    add_remap_arguments(parser, (*topics.SENSOR_INPUTS, topics.TRUTH_CAMERA_POSE))


def add_lod_argument(parser: argparse.ArgumentParser) -> None:
    """``--lod N``: the LOD choice handed to the graph's store node."""
    lod_choice.add_lod_argument(parser, "the store draws each object")


def evaluate(
    bag: Path,
    db: Path,
    workdir: Path,
    rate: float = 1.0,
    rrd_path: Path | None = None,
    domain_id: int | None = None,
    max_fixes: int = 0,
    edge_tracking: bool = True,
    remap: TopicRemap | None = None,
    max_lod: int | None = None,
) -> dict:
    """Run the graph on ``bag`` (its topics renamed by ``remap``, the store's LOD choice
    ``max_lod``; outputs recorded under ``workdir``) and score it; ``result["lod"]`` is the
    choice ("highest" or 0-4)."""
    from cityar_tracker.graph.graph_run import phone_topics, run_graph_on_bag
    from cityar_tracker.graph.graph_scoring import score_run

    for path, what in ((bag, "bag"), (db, "database")):
        if not path.exists():
            raise TrackerError(f"no {what} at {path}")
    # The nodes may run elsewhere than here: hand them absolute paths.
    bag, db, workdir = bag.resolve(), db.resolve(), workdir.resolve()
    remap = remap or TopicRemap()
    phone_topics(bag, remap)  # a bad remap or a bag without sensor topics fails before the run
    recorded = workdir / "recorded"
    code = run_graph_on_bag(
        bag,
        db,
        recorded,
        rrd_path=rrd_path,
        rate=rate,
        domain_id=domain_id,
        max_fixes=max_fixes,
        edge_tracking=edge_tracking,
        remap=remap,
        max_lod=max_lod,
    )
    if not recorded.exists():
        raise TrackerError("the graph run recorded nothing (see the node logs above)")
    result = score_run(bag, recorded, db, remap, rrd_path)
    result["launch_exit_code"] = code
    result["lod"] = "highest" if max_lod is None else max_lod
    return result


def _num(value: float | None, fmt: str, unit: str = "") -> str:
    import math

    if value is None or not math.isfinite(value):
        return "–"
    return f"{value:{fmt}}{unit}"


def dropped_line(dropped: dict[str, dict[str, int]]) -> str:
    """The inputs the nodes' validation dropped, by node and reason, in one line."""
    parts = [
        f"{node} {sum(reasons.values())} ("
        + ", ".join(f"{reason} {n}" for reason, n in reasons.items())
        + ")"
        for node, reasons in dropped.items()
        if sum(reasons.values())
    ]
    return "; ".join(parts) if parts else "none"


def summary_lines(result: dict) -> list[str]:
    """The scores as a few lines of text (what `cityar eval` prints without ``--json``)."""
    f, t = result["fixes"], result["tracking"]
    lines = [
        f"{'fixes:':14} n={f['n']} of {f['tried']} tried  "
        f"{_num(f['per_s'], '.2f', '/s')} of camera data  "
        f"residual {_num(f['residual_px_median'], '.2f', ' px')} median  "
        f"σ {_num(f['sigma_position_m'], '.3f', ' m')}, {_num(f['sigma_rotation_deg'], '.2f', '°')}"
        " median",
        f"{'tracked:':14} n={t['n']}  σ {_num(t['sigma_position_m'], '.3f', ' m')} median",
        f"{'fused:':14} {_num(100 * result['fused_coverage'], '.0f', ' %')} of "
        f"{result['frames']} camera frames",
    ]
    augmented = result.get("augmented")
    if augmented is not None:
        lines.append(
            f"{'augmented:':14} {_num(100 * augmented['share'], '.0f', ' %')} of the camera frames"
        )
    lines.append(f"{'dropped:':14} {dropped_line(result.get('dropped', {}))}")
    lines.append(f"{'model LOD:':14} {result.get('lod', 'highest')} (the store's choice)")
    if not result["ground_truth"]:
        lines.append(result["not_scored"])
        return lines
    for label, key in (("absolute pose", "absolute_pose"), ("tracked pose", "tracked_pose"),
                       ("fused pose", "fused")):  # fmt: skip
        s = result[key]
        if s["n"]:
            lines.append(
                f"{label + ':':14} n={s['n']}  {s['position_err_m']:.3f} m  "
                f"{s['rotation_err_deg']:.2f}°"
            )
    lines.append(
        f"{'overlay:':14} {_num(result['overlay_px'], '.2f', ' px')} mean, "
        f"p95 {_num(result['overlay']['px_p95'], '.2f', ' px')}"
    )
    return lines


def run(args: argparse.Namespace) -> int:
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    tmp = None
    try:
        remap = remap_from_arguments(args)
        if args.keep:
            args.keep.mkdir(parents=True, exist_ok=True)
            workdir = args.keep
        else:
            tmp = tempfile.mkdtemp(prefix="cityar-eval-")
            workdir = Path(tmp)
        rrd = args.rrd.resolve() if args.rrd else None
        if args.fixes < 0:
            raise TrackerError(f"--fixes must be 0 or more, got {args.fixes}")
        result = evaluate(
            args.bag,
            args.db,
            workdir,
            rate=args.rate,
            rrd_path=rrd,
            domain_id=args.domain_id,
            max_fixes=args.fixes,
            edge_tracking=not args.no_tracking,
            remap=remap,
            max_lod=args.lod,
        )
    except TrackerError as err:
        print(f"cityar eval: {err}", file=sys.stderr)
        return 1
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        from cityar_tracker.graph.graph_scoring import json_ready

        print(json.dumps(json_ready(result), allow_nan=False))
    else:
        print("\n".join(summary_lines(result)))
    return 0 if result["launch_exit_code"] == 0 else 1
