"""`cityar demo`: the main job end to end on the shipped model and bag, or on any recording.

1. imports the CityGML model (the shipped LOD4 one, or ``--model``) into ``out/demo.sqlite``
   (``cityar import``);
2. starts the whole graph with the launcher (every node its own process), replays the bag (the
   shipped door-approach bag, or ``--bag``: any rosbag2 recording, MCAP or sqlite3, its topics
   remapped onto the contract's with ``--remap`` / ``--remap-file``) through it and records the
   outputs (``cityar eval``'s run);
3. writes ``out/demo.rrd`` (the render node's rerun log), ``out/report.md`` (what the graph did —
   fixes, their residuals and σ, tracking, coverage, latencies, inputs — and, when the bag has the
   simulator's ground truth, the accuracy against it and the thesis's numbers; without truth the
   report says the errors are not scored), ``out/scores.json`` and ``out/augmented.png`` (one
   augmented frame). The store draws each object at its highest LOD (``--lod N``: up to N); the
   report names the choice and the LODs the augmented frame's selection drew.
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
from cityar_tracker.graph.eval_command import add_lod_argument
from cityar_tracker.graph.topic_remap import TopicRemap, add_remap_arguments, remap_from_arguments

REPO = Path(__file__).resolve().parents[4]
DEMO_MODEL = REPO / "data" / "citygml" / "lod4_building_v2.gml"
BAGS = REPO / "bags"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, default=Path("out"), help="output directory (default out/)"
    )
    parser.add_argument(
        "--bag",
        type=Path,
        help="rosbag2 recording to replay, MCAP or sqlite3 (default: the shipped one in bags/); "
        "one without /ground_truth/* (the phone bridge's, another app's) gets a report of what "
        "needs no truth",
    )
    parser.add_argument("--model", type=Path, default=DEMO_MODEL, help="CityGML model of the bag")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID for the graph")
    add_lod_argument(parser)
    add_remap_arguments(parser, (*topics.SENSOR_INPUTS, topics.TRUTH_CAMERA_POSE))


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
    from cityar_tracker.graph.graph_run import phone_topics

    t0 = time.monotonic()
    out: Path = args.out
    try:
        remap = remap_from_arguments(args)
        bag = args.bag or shipped_bag()
        if not bag.exists():
            raise TrackerError(f"no bag at {bag}")
        phone_topics(bag, remap)  # a remap that does not fit the bag fails before the import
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
            bag,
            db,
            run_dir,
            rate=args.rate,
            rrd_path=rrd.resolve(),
            domain_id=args.domain_id,
            remap=remap,
            max_lod=args.lod,
        )
        png = out / "augmented.png"
        png.unlink(missing_ok=True)
        try:
            frame_note, result["lods_drawn"] = write_augmented_png(
                bag, db, run_dir / "recorded", png, remap, args.lod
            )
            picture: Path | None = png
        except TrackerError as err:
            # No augmented frame to draw is a finding of the run, not a failure of the demo.
            frame_note, picture = str(err), None
        elapsed = time.monotonic() - t0
        from cityar_tracker.graph.graph_scoring import json_ready

        (out / "scores.json").write_text(json.dumps(json_ready(result), indent=2, allow_nan=False))
        (out / "report.md").write_text(
            report_markdown(result, bag, elapsed, picture, frame_note, remap)
        )
    except TrackerError as err:
        print(f"cityar demo: {err}", file=sys.stderr)
        return 1
    print(
        f"\ncityar demo: done in {elapsed:.0f} s\n"
        + "\n".join(f"  {line}" for line in _summary(result))
        + f"\n  report: {out / 'report.md'}   picture: {picture or frame_note}\n"
        f"  open the recording with:  {_rerun_command()} {rrd}"
    )
    return 0 if result["launch_exit_code"] == 0 else 1


def _summary(result: dict) -> list[str]:
    f = result["fixes"]
    lines = [
        f"fixes: {f['n']} ({_fmt(f['per_s'])} per s of camera data), corner residual "
        f"{_fmt(f['residual_px_median'])} px median; fused pose at "
        f"{_fmt(result['fused_coverage'], 100, 0)} % of the camera frames"
    ]
    if not result["ground_truth"]:
        return [*lines, str(result["not_scored"])]
    a = result["absolute_pose"]
    return [
        *lines,
        f"absolute pose: {_fmt(a['position_err_m'], 100, 1)} cm, "
        f"{_fmt(a['rotation_err_deg'])}° mean (n={a['n']})",
        f"fused overlay: {_fmt(result['overlay_px'])} px mean, "
        f"{_fmt(result['overlay']['px_p95'])} px p95",
    ]


def write_augmented_png(
    bag: Path,
    db: Path,
    recorded: Path,
    png: Path,
    remap: TopicRemap | None = None,
    max_lod: int | None = None,
) -> tuple[str, list[int] | None]:
    """Render the model over the camera frame nearest the middle of the fused track with the fused
    pose (the overlay style the render node uses; the store's selection at LOD choice ``max_lod``)
    and save it; returns a one-line description and the lowest and highest LOD drawn (None:
    nothing drawn).
    The bag's camera topics are read as ``remap`` publishes them (compressed images, else raw);
    TrackerError when there is no fused pose or no camera frame to draw."""
    import cv2

    from cityar_render.overlay import OverlayRenderer
    from cityar_ros.camera_model import CameraModel
    from cityar_ros.errors import RosError
    from cityar_ros.image_messages import image_from_compressed, image_from_raw
    from cityar_store.city_store import CityStore
    from cityar_tracker.graph.graph_scoring import open_bag, read_camera_info, read_tracks

    remap = remap or TopicRemap()
    fused = read_tracks(recorded, (topics.CAMERA_POSE,))[topics.CAMERA_POSE]
    if len(fused) == 0:
        raise TrackerError("the graph published no /cityar/camera_pose: no augmented frame to draw")
    target_ns = int(fused.stamps_ns[len(fused) // 2])
    with open_bag(bag) as reader:
        present = sorted({c.topic for c in reader.connections})
        info_topic = remap.recorded(topics.CAMERA_INFO, present)
        best = None
        for image_topic, decode in (
            (topics.CAMERA_IMAGE_COMPRESSED, image_from_compressed),
            (topics.CAMERA_IMAGE, image_from_raw),
        ):
            source = remap.recorded(image_topic, present)
            conns = [c for c in reader.connections if c.topic == source]
            for conn, _, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                if best is None or abs(stamp - target_ns) < abs(best[0] - target_ns):
                    best = (stamp, msg, decode)
            if best is not None:
                break
    if best is None:
        raise TrackerError(f"{bag} has no camera images to draw on")
    if info_topic is None:
        raise TrackerError(f"{bag} has no {topics.CAMERA_INFO}: no camera to draw with")
    k, dist, (width, height) = read_camera_info(bag, info_topic)
    stamp_ns, msg, decode = best
    try:
        frame = decode(msg, "rgb")
    except RosError as err:
        raise TrackerError(f"the camera frame nearest the fused track's middle: {err}") from None
    ok, pose = fused.at(np.array([stamp_ns]), 50_000_000)
    if not ok[0]:
        raise TrackerError("no fused pose near the chosen camera frame")
    r, p = pose.r_map_from_cam[0], pose.p_map_cam_m[0]
    t_cam_from_map = invert_rigid(rigid_from_rt(r, p))
    with CityStore(db) as store:
        sel = store.select(p, in_map_frame=True, max_lod=max_lod)
    scene = dataclasses.replace(sel, selected_at_map_m=p)
    camera = CameraModel(k=k, width=width, height=height, dist=dist)
    with OverlayRenderer(camera) as renderer:
        renderer.set_scene(scene)
        augmented = renderer.overlay(frame, t_cam_from_map, "xray").augmented_rgb
    side_by_side = np.hstack([frame, augmented])
    cv2.imwrite(str(png), cv2.cvtColor(side_by_side, cv2.COLOR_RGB2BGR))
    t_rel = (stamp_ns - int(fused.stamps_ns[0])) / 1e9
    drawn = None if sel.lod_range is None else list(sel.lod_range)
    return (
        f"camera frame at {t_rel:.2f} s after the first fused pose, {sel.case} selection, "
        f"{lod_text(max_lod, drawn)}, x-ray style",
        drawn,
    )


def lod_text(asked: int | str | None, drawn: list[int] | None) -> str:
    """The LOD choice and what was drawn, in words: "LOD highest, drawn 2..3"."""
    choice = "highest" if asked is None or asked == "highest" else f"<= {asked}"
    if drawn is None:
        return f"LOD {choice}, nothing drawn"
    lods = "..".join(dict.fromkeys(str(n) for n in sorted(drawn)))
    return f"LOD {choice}, drawn {lods}"


def _fmt(value: float | None, scale: float = 1.0, digits: int = 2) -> str:
    if value is None or not np.isfinite(value):
        return "–"
    return f"{value * scale:.{digits}f}"


def _share(value: float | None) -> str:
    return f"{_fmt(value, 100, 0)} %"


def _measured_without_truth(result: dict) -> list[str]:
    """The report's table of what needs no ground truth."""
    f, t, frames = result["fixes"], result["tracking"], result["frames"]
    first = (
        f"; first fix {_fmt(result['first_fix_s'])} s after the first camera frame"
        if result["first_fix_s"] is not None
        else ""
    )
    augmented = result.get("augmented")
    lines = [
        "| | value |",
        "|---|---|",
        f"| camera frames | {frames} over {_fmt(result['camera_s'], 1, 1)} s |",
        f"| absolute-pose fixes (door PnP) | {f['n']} of {f['tried']} door runs, "
        f"{_fmt(f['per_s'])} per s of camera data{first} |",
        f"| their corners' reprojection residual (RMS, px) | {_fmt(f['residual_px_median'])} "
        f"median, {_fmt(f['residual_px'])} mean, {_fmt(f['residual_px_p95'])} p95 "
        f"(n = {f['residual_n']}) |",
        f"| their σ (RMS of the axes), position / rotation | "
        f"{_fmt(f['sigma_position_m'], 100, 1)} cm / {_fmt(f['sigma_rotation_deg'])}° median, "
        f"{_fmt(f['sigma_position_m_p95'], 100, 1)} cm / {_fmt(f['sigma_rotation_deg_p95'])}° p95 |",
        f"| model-edge tracked poses (between fixes) | {t['n']}, {_fmt(t['per_s'])} per s; "
        f"σ {_fmt(t['sigma_position_m'], 100, 1)} cm / {_fmt(t['sigma_rotation_deg'])}° median; "
        "edge residuals: not published by the graph |",
        f"| camera frames with a fused pose | {_share(result['fused_coverage'])} |",
    ]
    if augmented is not None:
        lines.append(
            f"| camera frames augmented (logged to the .rrd) | {_share(augmented['share'])} "
            f"({augmented['n']}) |"
        )
    lines.append(f"| IMU samples with an orientation | {_share(result['orientation_coverage'])} |")
    if "lod" in result:
        where = (
            " (the augmented frame's selection)"
            if "lods_drawn" in result
            else " (no augmented frame: what was drawn is not known)"
        )
        lines.append(
            f"| city model's LOD | {lod_text(result['lod'], result.get('lods_drawn'))}{where} |"
        )
    return lines


def _accuracy(result: dict) -> list[str]:
    a, f, o = result["absolute_pose"], result["fused"], result["overlay"]
    return [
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
    ]


def report_markdown(
    result: dict,
    bag: Path,
    elapsed_s: float,
    png: Path | None,
    frame_note: str,
    remap: TopicRemap | None = None,
) -> str:
    """The demo's report: what the graph did (no truth needed), the accuracy against the
    simulator's truth when the bag has it (else that it is not scored), latencies, inputs.
    ``png`` None: no augmented frame was drawn, ``frame_note`` says why."""
    lat = result["latency"]
    machine = (
        f"{platform.machine()}, {platform.system()} {platform.release()}, {_cpu_count()} cores"
    )
    played = f", its topics remapped ({remap.describe()})" if remap else ""
    lines = [
        "# CityAR demo report",
        "",
        f"Bag `{bag.name}` replayed through the full graph (every node its own process){played} "
        f"in {elapsed_s:.0f} s on {machine}, no GPU.",
        "",
    ]
    if png is not None:
        lines += [
            f"![augmented frame]({png.name})",
            "",
            f"Left: the camera frame; right: the model overlaid with the fused pose ({frame_note}).",
        ]
    else:
        lines.append(f"No augmented frame drawn: {frame_note}.")
    lines += [
        "",
        "## What the graph did (needs no ground truth)",
        "",
        *_measured_without_truth(result),
    ]
    lines += ["", "## Accuracy against the simulator's ground truth", ""]
    if result["ground_truth"]:
        lines += _accuracy(result)
    else:
        lines.append(
            f"No ground truth in the bag: errors not scored (it has no `{topics.TRUTH_CAMERA_POSE}`;"
            " the figures above need none)."
        )
    lines += [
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
    rows = [(label, lat[key]) for key, label in names.items()]
    augmented = result.get("augmented")
    if augmented is not None:
        rows.append(
            ("camera frame → augmented frame logged (render node)", augmented["latency_ms"])
        )
    for label, s in rows:
        lines.append(
            f"| {label} | {s['n']} | {_fmt(s['mean'])} ms | {_fmt(s['median'])} ms | {_fmt(s['p95'])} ms |"
        )
    lines += [
        "",
        "Thesis (Pixel 2 XL): door detection 215 ms mean at 480×360; the optical pose was the slow,",
        "intermittent part the IMU bridged (4.3.3).",
        "",
        "## Inputs",
        "",
        "| topic | in the bag | reached the recorder |",
        "|---|---|---|",
    ]
    for topic, counts in result["inputs"].items():
        reached = "–" if counts["recorded"] is None else str(counts["recorded"])
        lines.append(f"| `{topic}` | {counts['in_bag']} | {reached} |")
    lines += ["", "## Inputs dropped at the nodes' edge (from `/diagnostics`)", ""]
    dropped = {n: r for n, r in result.get("dropped", {}).items() if sum(r.values())}
    if dropped:
        lines += ["| node | reason | dropped |", "|---|---|---|"]
        for node, reasons in dropped.items():
            lines += [f"| {node} | {reason} | {n} |" for reason, n in reasons.items() if n]
    else:
        lines.append("None: every input the nodes got passed their validation.")
    lines += [
        "",
        "Why a valid frame got no fix or no pose (no orientation near its stamp, no door found,",
        "too uncertain, …) is in the nodes' log lines.",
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
