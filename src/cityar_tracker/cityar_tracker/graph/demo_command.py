"""`cityar demo`: the main job end to end on the shipped model and bag.

1. imports the shipped LOD4 CityGML model into ``out/demo.sqlite`` (``cityar import``);
2. starts the whole graph with the launcher (every node its own process), replays the shipped
   door-approach bag through it and records the outputs (``cityar eval``'s run);
3. writes ``out/demo.rrd`` (the render node's rerun log), ``out/report.md`` (accuracy against the
   truth and the thesis's numbers, latencies) and ``out/augmented.png`` (one augmented frame).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from cityar_ros import topics
from cityar_ros.rigid_transform import invert_rigid, rigid_from_rt
from cityar_tracker.errors import TrackerError

REPO = Path(__file__).resolve().parents[4]
DEMO_MODEL = REPO / "data" / "citygml" / "lod4_building_v2.gml"
BAGS = REPO / "bags"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, default=Path("out"), help="output directory (default out/)"
    )
    parser.add_argument(
        "--bag", type=Path, help="bag to replay (default: the shipped one in bags/)"
    )
    parser.add_argument("--model", type=Path, default=DEMO_MODEL, help="CityGML model of the bag")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID for the graph")


def shipped_bag() -> Path:
    """The door-approach bag in bags/ (a rosbag2 directory)."""
    bags = sorted(p.parent for p in BAGS.glob("*/metadata.yaml"))
    if not bags:
        raise TrackerError(f"no bag in {BAGS}: regenerate it with `make bags`")
    preferred = [b for b in bags if "door" in b.name]
    return (preferred or bags)[0]


def _import_model(model: Path, db: Path) -> None:
    cmd = [
        sys.executable,
        "-m",
        "cityar_tracker.cli",
        "import",
        str(model),
        "--db",
        str(db),
        "--replace",
    ]
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        raise TrackerError(f"importing {model} failed:\n{result.stderr.strip()}")


def run(args: argparse.Namespace) -> int:
    from cityar_tracker.graph.eval_command import evaluate

    t0 = time.monotonic()
    out: Path = args.out
    try:
        bag = args.bag or shipped_bag()
        out.mkdir(parents=True, exist_ok=True)
        db = out / "demo.sqlite"
        print(f"cityar demo: importing {args.model.name} -> {db}", file=sys.stderr)
        _import_model(args.model, db)
        run_dir = out / "demo_run"
        shutil.rmtree(run_dir, ignore_errors=True)
        run_dir.mkdir()
        rrd = out / "demo.rrd"
        rrd.unlink(missing_ok=True)
        print(f"cityar demo: replaying {bag.name} through the graph", file=sys.stderr)
        result = evaluate(
            bag, db, run_dir, rate=args.rate, rrd_path=rrd.resolve(), domain_id=args.domain_id
        )
        png = out / "augmented.png"
        frame_note = write_augmented_png(bag, db, run_dir / "recorded", png)
        elapsed = time.monotonic() - t0
        from cityar_tracker.graph.graph_scoring import json_ready

        (out / "scores.json").write_text(json.dumps(json_ready(result), indent=2, allow_nan=False))
        (out / "report.md").write_text(report_markdown(result, bag, elapsed, png, frame_note))
    except TrackerError as err:
        print(f"cityar demo: {err}", file=sys.stderr)
        return 1
    a = result["absolute_pose"]
    print(
        f"\ncityar demo: done in {elapsed:.0f} s\n"
        f"  absolute pose: {a['position_err_m'] * 100:.1f} cm, {a['rotation_err_deg']:.2f}° mean (n={a['n']})\n"
        f"  fused overlay: {result['overlay_px']:.2f} px mean, {result['overlay']['px_p95']:.2f} px p95\n"
        f"  report: {out / 'report.md'}   picture: {png}\n"
        f"  open the recording with:  {_rerun_command()} {rrd}"
    )
    return 0 if result["launch_exit_code"] == 0 else 1


def write_augmented_png(bag: Path, db: Path, recorded: Path, png: Path) -> str:
    """Render the model over the camera frame nearest the middle of the fused track with the fused
    pose (the overlay style the render node uses) and save it; returns a one-line description."""
    import cv2

    from cityar_render.overlay import OverlayRenderer
    from cityar_ros.camera_model import CameraModel
    from cityar_store.city_store import CityStore
    from cityar_tracker.graph.graph_scoring import open_bag, read_camera_info, read_tracks

    fused = read_tracks(recorded, (topics.CAMERA_POSE,))[topics.CAMERA_POSE]
    if len(fused) == 0:
        raise TrackerError("the graph published no /cityar/camera_pose: no augmented frame to draw")
    k, dist, (width, height) = read_camera_info(bag)
    target_ns = int(fused.stamps_ns[len(fused) // 2])
    frame = None
    with open_bag(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topics.CAMERA_IMAGE_COMPRESSED]
        best = None
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if best is None or abs(stamp - target_ns) < abs(best[0] - target_ns):
                best = (stamp, bytes(msg.data))
    if best is None:
        raise TrackerError(f"{bag} has no compressed camera images")
    stamp_ns, jpeg = best
    frame = cv2.cvtColor(
        cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB
    )
    ok, pose = fused.at(np.array([stamp_ns]), 50_000_000)
    if not ok[0]:
        raise TrackerError("no fused pose near the chosen camera frame")
    r, p = pose.r_map_from_cam[0], pose.p_map_cam_m[0]
    t_cam_from_map = invert_rigid(rigid_from_rt(r, p))
    with CityStore(db) as store:
        sel = store.select(p, in_map_frame=True)
    scene = dataclasses.replace(sel, selected_at_map_m=p)
    camera = CameraModel(k=k, width=width, height=height, dist=dist)
    with OverlayRenderer(camera) as renderer:
        renderer.set_scene(scene)
        augmented = renderer.overlay(frame, t_cam_from_map, "xray").augmented_rgb
    side_by_side = np.hstack([frame, augmented])
    cv2.imwrite(str(png), cv2.cvtColor(side_by_side, cv2.COLOR_RGB2BGR))
    t_rel = (stamp_ns - int(fused.stamps_ns[0])) / 1e9
    return f"camera frame at {t_rel:.2f} s after the first fused pose, {sel.case} selection, x-ray style"


def _fmt(value: float | None, scale: float = 1.0, digits: int = 2) -> str:
    if value is None or not np.isfinite(value):
        return "–"
    return f"{value * scale:.{digits}f}"


def report_markdown(result: dict, bag: Path, elapsed_s: float, png: Path, frame_note: str) -> str:
    a, f, o, lat = result["absolute_pose"], result["fused"], result["overlay"], result["latency"]
    machine = (
        f"{platform.machine()}, {platform.system()} {platform.release()}, {_cpu_count()} cores"
    )
    lines = [
        "# CityAR demo report",
        "",
        f"Bag `{bag.name}` replayed through the full graph (every node its own process) in "
        f"{elapsed_s:.0f} s on {machine}, no GPU.",
        "",
        f"![augmented frame]({png.name})",
        "",
        f"Left: the simulated camera frame; right: the model overlaid with the fused pose ({frame_note}).",
        "",
        "## Accuracy against the simulator's ground truth",
        "",
        "| | n | position mean | median | p95 | rotation mean | median | p95 | thesis (5.4.1) |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| absolute pose (door PnP) | {a['n']} | {_fmt(a['position_err_m'], 100)} cm | "
        f"{_fmt(a['position_err_m_median'], 100)} cm | {_fmt(a['position_err_m_p95'], 100)} cm | "
        f"{_fmt(a['rotation_err_deg'])}° | {_fmt(a['rotation_err_deg_median'])}° | "
        f"{_fmt(a['rotation_err_deg_p95'])}° | 17 cm, 2.5° mean |",
        f"| fused pose (at camera frames) | {f['n']} | {_fmt(f['position_err_m'], 100)} cm | "
        f"{_fmt(f['position_err_m_median'], 100)} cm | {_fmt(f['position_err_m_p95'], 100)} cm | "
        f"{_fmt(f['rotation_err_deg'])}° | {_fmt(f['rotation_err_deg_median'])}° | "
        f"{_fmt(f['rotation_err_deg_p95'])}° | – |",
        "",
        f"Overlay misalignment of the model's door corners: {_fmt(result['overlay_px'])} px mean, "
        f"{_fmt(o['px_median'])} px median, {_fmt(o['px_p95'])} px p95 over {o['n']} frames "
        f"(fused pose at {_fmt(result['fused_coverage'], 100, 0)} % of the {result['frames']} frames; "
        f"first optical fix {_fmt(result['first_fix_s'])} s into the bag).",
        "",
        "## Latencies through the graph (DDS, separate processes)",
        "",
        "| path | n | mean | median | p95 |",
        "|---|---|---|---|---|",
    ]
    names = {
        "absolute_pose_ms": "camera frame → /cityar/absolute_pose",
        "orientation_ms": "IMU sample → /cityar/imu/data",
        "fused_pose_ms": "IMU sample → /cityar/camera_pose",
    }
    for key, label in names.items():
        s = lat[key]
        lines.append(
            f"| {label} | {s['n']} | {_fmt(s['mean'])} ms | {_fmt(s['median'])} ms | {_fmt(s['p95'])} ms |"
        )
    lines += [
        "",
        "Thesis (Pixel 2 XL): door detection 215 ms mean at 480×360; the optical pose was the slow,",
        "intermittent part the IMU bridged (4.3.3).",
        "",
        f"Open the recording: `{_rerun_command()} out/demo.rrd`.",
        "",
    ]
    return "\n".join(lines)


def _rerun_command() -> str:
    """The viewer shipped in this venv, as a user would type it from here."""
    viewer = Path(sys.executable).parent / "rerun"
    try:
        return str(viewer.relative_to(Path.cwd()))
    except ValueError:
        return str(viewer)


def _cpu_count() -> int:
    import os

    return os.cpu_count() or 0
