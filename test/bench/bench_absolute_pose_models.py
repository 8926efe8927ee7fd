"""Bench: the absolute pose offline on door approaches simulated in every shipped model that has
doors, over several simulator seeds — fixes, errors and **wrong fixes** per model and seed.

A wrong fix is a published pose more than ``WRONG_POSITION_M`` or ``WRONG_ROTATION_DEG`` from the
truth (issue #21: none may be published). Each (model, seed) is simulated once with the
simulator's defaults for that seed (`cityar simulate DB --scenario door-approach --seed S`) into
``build/bench_models/`` (kept between runs; delete it to simulate again), then every camera frame
goes through `AbsolutePoseEstimator.estimate` with what the node would have as a prior: gravity
from the orientation filter (the truth's, tilted by 0.5°), a heading off by a constant
magnetometer bias of 15° (σ 0.6 rad, the graph's) and a coarse position off by a constant 2 m
per horizontal axis (σ 3 m, GNSS-like), and, as the node has them, the model edges in sight
(``DoorCandidates.tracking_edges``). One thread (``cv2.setNumThreads(1)``), as the node runs.
Each recording runs twice: without and with the fix's uncertainty limits
(``AbsolutePoseConfig.max_position_sigma_m`` / ``max_rotation_sigma_deg``), and the fixes' own
σ (the root of their covariance's position and rotation trace) and corner RMS without the limits
are printed for right and wrong fixes apart.

Models: the two shipped ones with doors and the parametric buildings of ``cityar
generate-buildings`` for the seeds ``CITYAR_GENERATED`` lists (default 1–5: models nothing was
tuned on, LOD3 facades with reveals, plinths, single and double doors, LOD2 neighbours).
Detectors: the default (edges confirmed by the learned stage) and the edge stage alone.

Run: ``make bench`` or ``.venv/bin/pytest test/bench/bench_absolute_pose_models.py -s -o
addopts="" -o python_files="bench_*.py"``; ``CITYAR_SEEDS=11,12`` picks seeds,
``CITYAR_POSE_CONFIGS=1`` the configurations (by position in ``ALL_CONFIGS``). Prints tables;
asserts nothing.
"""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from cityar_ros import topics
from cityar_ros.camera_model import CameraModel
from cityar_tracker.absolute_pose.absolute_pose import AbsolutePoseConfig, AbsolutePoseEstimator
from cityar_tracker.absolute_pose.door_association import CoarsePose
from cityar_tracker.absolute_pose.door_candidates import DoorCandidates
from cityar_tracker.absolute_pose.door_detector import DoorDetector, DoorDetectorConfig
from cityar_tracker.graph.graph_scoring import open_bag, read_camera_info

REPO = Path(__file__).resolve().parents[2]
CACHE = REPO / "build" / "bench_models"
GENERATED = tuple(
    f"generated_{int(g)}" for g in os.environ.get("CITYAR_GENERATED", "1,2,3,4,5").split(",") if g
)
MODELS = ("lod4_building_v2.gml", "Building_LOD3-EPSG25832.gml", *GENERATED)
SEEDS = tuple(int(s) for s in os.environ.get("CITYAR_SEEDS", "11,12,13").split(","))
WRONG_POSITION_M = 0.3
WRONG_ROTATION_DEG = 2.0
HEADING_BIAS_RAD = np.radians(15.0)
POSITION_BIAS_M = np.array([2.0, -2.0, 0.0])
DOOR_RADIUS_M = 30.0
EDGE_RADIUS_M = 6.0


@dataclass(frozen=True)
class Frame:
    """One camera frame: JPEG bytes, the true camera pose (map ← camera_optical), and whether
    a model door is in view (the simulator's truth)."""

    jpeg: np.ndarray
    r_map_from_cam: np.ndarray
    p_map_cam_m: np.ndarray
    door_in_view: bool
    stamp_ns: int


def _cityar(*args: str) -> None:
    cityar = Path(sys.executable).parent / "cityar"
    done = subprocess.run([str(cityar), *args], capture_output=True, text=True, timeout=1800)
    if done.returncode != 0:
        raise RuntimeError(f"cityar {' '.join(args)} failed:\n{done.stderr[-2000:]}")


def _recording(model: str, seed: int) -> tuple[Path, Path]:
    """(city database, bag) of ``model`` and ``seed``, made when missing."""
    CACHE.mkdir(parents=True, exist_ok=True)
    db = CACHE / f"{Path(model).stem}.sqlite"
    if not db.exists():
        source = REPO / "data" / "citygml" / model
        if model.startswith("generated_"):
            source = CACHE / f"{model}.gml"
            seed_text = model.removeprefix("generated_")
            _cityar("generate-buildings", "--seed", seed_text, "--out", str(source), "--replace")
        _cityar("import", str(source), "--db", str(db))
    bag = CACHE / f"{Path(model).stem}_seed{seed}"
    if not (bag / "metadata.yaml").exists():
        _cityar("simulate", str(db), "--scenario", "door-approach", "--seed", str(seed),
                "--out", str(bag))  # fmt: skip
    return db, bag


def _frames(bag: Path) -> list[Frame]:
    truth: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    images: dict[int, np.ndarray] = {}
    doors: dict[int, bool] = {}
    wanted = (topics.TRUTH_CAMERA_POSE, topics.CAMERA_IMAGE_COMPRESSED, topics.TRUTH_DOORS)
    with open_bag(bag) as reader:
        conns = [c for c in reader.connections if c.topic in wanted]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if conn.topic == topics.TRUTH_CAMERA_POSE:
                q, p = msg.pose.orientation, msg.pose.position
                r = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
                truth[stamp] = (r, np.array([p.x, p.y, p.z]))
            elif conn.topic == topics.TRUTH_DOORS:
                doors[stamp] = len(msg.doors) > 0
            else:
                images[stamp] = np.frombuffer(msg.data, np.uint8).copy()
    return [
        Frame(images[s], *truth[s], doors.get(s, False), s) for s in sorted(images) if s in truth
    ]


def _coarse(frame: Frame, rng: np.random.Generator) -> CoarsePose:
    tilt = rng.normal(0.0, np.radians(0.5) / np.sqrt(2), 2)
    r_noise = Rotation.from_rotvec([*tilt, 0.0]) * Rotation.from_rotvec([0, 0, HEADING_BIAS_RAD])
    r_coarse = r_noise.as_matrix() @ frame.r_map_from_cam
    return CoarsePose(
        gravity_down_cam=r_coarse.T @ [0.0, 0.0, -1.0],
        r_map_from_cam=r_coarse,
        heading_sigma_rad=0.6,
        position_map_m=frame.p_map_cam_m + POSITION_BIAS_M,
        position_sigma_m=3.0,
    )


def _run(db: Path, bag: Path, config: AbsolutePoseConfig, detector: DoorDetectorConfig) -> dict:
    rng = np.random.default_rng(3)
    k, dist, (width, height) = read_camera_info(bag)
    camera = CameraModel(k=k, width=width, height=height, dist=np.asarray(dist, np.float64)[:5])
    candidates = DoorCandidates(str(db), DOOR_RADIUS_M, EDGE_RADIUS_M)
    estimator = AbsolutePoseEstimator(detector=DoorDetector(detector), config=config)
    frames = _frames(bag)
    pos_err, rot_err, sigma_m, sigma_deg, rms, ms = [], [], [], [], [], []
    # The rate goal: a right fix in every second a door is in view.
    start_ns = frames[0].stamp_ns if frames else 0
    door_seconds = {(f.stamp_ns - start_ns) // 1_000_000_000 for f in frames if f.door_in_view}
    fixed_seconds: set[int] = set()
    for frame in frames:
        image = cv2.imdecode(frame.jpeg, cv2.IMREAD_COLOR)
        coarse = _coarse(frame, rng)
        doors = candidates.near(coarse.position_map_m, coarse.position_sigma_m)
        result = estimator.estimate(
            image, camera, doors, coarse, edges_at=candidates.tracking_edges
        )
        ms.append(result.latency_ms)
        if result.success:
            pos_err.append(float(np.linalg.norm(result.t_map_from_cam[:3, 3] - frame.p_map_cam_m)))
            turn = Rotation.from_matrix(frame.r_map_from_cam.T @ result.t_map_from_cam[:3, :3])
            rot_err.append(float(np.degrees(turn.magnitude())))
            if pos_err[-1] <= WRONG_POSITION_M and rot_err[-1] <= WRONG_ROTATION_DEG:
                fixed_seconds.add((frame.stamp_ns - start_ns) // 1_000_000_000)
            cov = result.covariance
            sigma_m.append(float(np.sqrt(np.trace(cov[:3, :3]))))
            sigma_deg.append(float(np.degrees(np.sqrt(np.trace(cov[3:, 3:])))))
            rms.append(result.reprojection_error_px)
    pos, rot = np.array(pos_err), np.array(rot_err)
    wrong = (pos > WRONG_POSITION_M) | (rot > WRONG_ROTATION_DEG)
    fixes = np.array([sigma_m, sigma_deg, rms]).reshape(3, -1)
    return {
        "size": f"{width}×{height}",
        "frames": len(frames),
        "in_view": sum(f.door_in_view for f in frames),
        "door_s": len(door_seconds),
        "fixed_s": len(door_seconds & fixed_seconds),
        "fixes": len(pos),
        "wrong": int(wrong.sum()),
        "pos_cm": pos[~wrong] * 100.0,
        "rot_deg": rot[~wrong],
        "worst_wrong": (float(pos[wrong].max()), float(rot[wrong].max())) if wrong.any() else None,
        "ms": np.array(ms),
        # σ position (m), σ rotation (°), corner RMS (px) of the right and of the wrong fixes.
        "right_fixes": fixes[:, ~wrong],
        "wrong_fixes": fixes[:, wrong],
    }


# Without and with the uncertainty limits of a fix (AbsolutePoseConfig's defaults), with the
# default detector and with its edge stage alone.
ALL_CONFIGS = (
    (
        "no σ limit",
        AbsolutePoseConfig(max_position_sigma_m=0.0, max_rotation_sigma_deg=0.0),
        DoorDetectorConfig(),
    ),
    ("σ limits", AbsolutePoseConfig(), DoorDetectorConfig()),
    ("σ limits, edges only", AbsolutePoseConfig(), DoorDetectorConfig(door_net=False)),
)
# CITYAR_POSE_CONFIGS picks some by their position (0, 1, 2), e.g. "1": the default alone.
CONFIGS = tuple(
    ALL_CONFIGS[int(i)] for i in os.environ.get("CITYAR_POSE_CONFIGS", "0,1,2").split(",") if i
)


def _stats(a: np.ndarray, unit: str) -> str:
    if not len(a):
        return "–"
    return f"{a.mean():.1f} / {np.median(a):.1f} / {np.percentile(a, 95):.1f} {unit}"


def _percentiles(values: np.ndarray) -> str:
    a = np.asarray(values, np.float64)
    if not len(a):
        return "–"
    return " / ".join(f"{v:.2f}" for v in np.nanpercentile(a, [5, 50, 95]))


def test_absolute_pose_on_every_model_and_seed() -> None:
    cv2.setNumThreads(1)
    print(
        f"\nabsolute pose offline, door approach, seeds {SEEDS}: wrong = more than "
        f"{WRONG_POSITION_M} m or {WRONG_ROTATION_DEG}° off; prior: heading bias "
        f"{np.degrees(HEADING_BIAS_RAD):.0f}°, position bias {POSITION_BIAS_M[:2].tolist()} m"
    )
    print(
        "| model | seed | size | fix acceptance | frames (door in view) | fixes | wrong | pos mean "
        "/ median / p95 (right fixes) | rot mean / median / p95 | worst wrong (m, °) | ms median "
        "| seconds with a door: with a right fix |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    totals = {
        name: {"fixes": 0, "wrong": 0, "in_view": 0, "door_s": 0, "fixed_s": 0}
        for name, _, _ in CONFIGS
    }
    unlimited: dict[str, list[np.ndarray]] = {"right_fixes": [], "wrong_fixes": []}
    for model, seed, (name, config, detector) in itertools.product(MODELS, SEEDS, CONFIGS):
        db, bag = _recording(model, seed)
        r = _run(db, bag, config, detector)
        for key in totals[name]:
            totals[name][key] += r[key]
        if not (config.max_position_sigma_m or config.max_rotation_sigma_deg):
            for kind in unlimited:
                unlimited[kind].append(r[kind])
        worst = "–"
        if r["worst_wrong"] is not None:
            worst = f"{r['worst_wrong'][0]:.2f}, {r['worst_wrong'][1]:.1f}"
        print(
            f"| {Path(model).stem} | {seed} | {r['size']} | {name} | {r['frames']} ({r['in_view']}) "
            f"| {r['fixes']} | {r['wrong']} | {_stats(r['pos_cm'], 'cm')} "
            f"| {_stats(r['rot_deg'], '°')} | {worst} | {np.median(r['ms']):.1f} "
            f"| {r['door_s']}: {r['fixed_s']} |"
        )
    for name, total in totals.items():
        print(
            f"all, {name}: {total['fixes']} fixes on {total['in_view']} frames with a door in "
            f"view, {total['wrong']} wrong; a right fix in {total['fixed_s']} of the "
            f"{total['door_s']} seconds with a door in view"
        )
    print("\nwithout the σ limits:")
    print(
        "| fixes | n | σ position m p5 / median / p95 | σ rotation ° p5 / median / p95 "
        "| corner RMS px p5 / median / p95 |"
    )
    print("|---|---|---|---|---|")
    for kind, parts in unlimited.items():
        if not parts:
            continue
        sigma_m, sigma_deg, rms = np.concatenate(parts, axis=1)
        print(
            f"| {kind.removesuffix('_fixes')} | {len(rms)} | {_percentiles(sigma_m)} | {_percentiles(sigma_deg)} "
            f"| {_percentiles(rms)} |"
        )
