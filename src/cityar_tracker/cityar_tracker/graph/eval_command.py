"""`cityar eval BAG --db DB --json`: run the graph on a simulated bag and score it against the
bag's ground truth (absolute pose, fused pose, overlay reprojection of the model's door corners)."""

from __future__ import annotations

import argparse
import json
import shutil
import signal
import sys
import tempfile
from pathlib import Path

import numpy as np

from cityar_tracker.errors import TrackerError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=Path, help="simulated rosbag2 with /ground_truth/* topics")
    parser.add_argument(
        "--db", type=Path, required=True, help="the city database of the bag's model"
    )
    parser.add_argument("--json", action="store_true", help="print the scores as one JSON object")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    parser.add_argument("--keep", type=Path, help="keep the recorded outputs in this directory")
    parser.add_argument("--rrd", type=Path, help="also run the renderer, logging to this .rrd file")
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


def door_corner_points(db: Path) -> np.ndarray:
    """Every door's 4 corners (map, m) — the model points the overlay error is measured on."""
    from cityar_store.city_store import CityStore

    with CityStore(db) as store:
        doors = store.doors()
    if not doors:
        raise TrackerError(f"{db} has no doors to score the overlay on")
    return np.vstack([d.corners.corners_map_m for d in doors])


def evaluate(
    bag: Path,
    db: Path,
    workdir: Path,
    rate: float = 1.0,
    rrd_path: Path | None = None,
    domain_id: int | None = None,
    max_fixes: int = 0,
    edge_tracking: bool = True,
) -> dict:
    """Run the graph on ``bag`` (outputs recorded under ``workdir``) and score it."""
    from cityar_tracker.graph.graph_run import run_graph_on_bag
    from cityar_tracker.graph.graph_scoring import score_run

    for path, what in ((bag, "bag"), (db, "database")):
        if not path.exists():
            raise TrackerError(f"no {what} at {path}")
    # The nodes may run elsewhere than here: hand them absolute paths.
    bag, db, workdir = bag.resolve(), db.resolve(), workdir.resolve()
    points = door_corner_points(db)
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
    )
    if not recorded.exists():
        raise TrackerError("the graph run recorded nothing (see the node logs above)")
    result = score_run(bag, recorded, points)
    result["launch_exit_code"] = code
    return result


def run(args: argparse.Namespace) -> int:
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    tmp = None
    try:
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
        for label, key in (("absolute pose", "absolute_pose"), ("tracked pose", "tracked_pose"),
                           ("fused pose", "fused")):  # fmt: skip
            s = result[key]
            if s["n"]:
                print(
                    f"{label + ':':14} n={s['n']}  {s['position_err_m']:.3f} m  "
                    f"{s['rotation_err_deg']:.2f}°"
                )
        p95 = result["overlay"]["px_p95"]
        print(f"overlay:       {result['overlay_px']:.2f} px mean, p95 {p95:.2f} px")
    return 0 if result["launch_exit_code"] == 0 else 1
