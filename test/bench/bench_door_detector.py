"""Bench: the door detector on labelled images, as the thesis measured it (5.3: Table 5.6,
Figs 5.15–5.17, 5.19).

Run: ``.venv/bin/pytest test/bench/bench_door_detector.py -s -o addopts=""``. Prints tables;
asserts nothing about time.

Images: the simulator's ``door-images`` set (``CITYAR_DOOR_IMAGES=DIR`` with its labels.json, or
generated here at 1280×960 from the LOD4 sample: ``cityar import`` + ``cityar simulate``: 80 door
images and 80 door-free ones, 20 of the walls around the door views and 60 of posters, framed
pictures, whiteboards, cupboards, windows, bare walls, corridor-like views and facades, so that
one false positive is 1.25 % of TN, not 5 %), and
this project's synthetic door photographs (test/pose/door_scenes.py: wooden, glass, metal,
framed, open and painted doors, clutter, poor light). Each image is area-downscaled to the
thesis's resolutions 240×180 … 1280×960. The simulator's images are undistorted first (same K),
as the tracker does before detecting, and their truth with them. A door counts as detected (TP)
when a detection overlaps a true door with IoU > 0.75; a door-free image with a detection is an
FP. Corner error: distance of the matched detection's corners to the truth (px of that
resolution), over the corners the image shows; corners the labels mark as hidden (a wall's
reveal covers a door's near post at an angle) are reported apart, and so is the TP rate of the
doors the image shows whole ("TP whole": all four corners visible) and of what the image shows
of each door ("TP shown": IoU > 0.75 with the convex hull of its pixels, the labels' visible
outline: the quadrilateral a detector can find behind a reveal). Time: per image, one
thread, wall and CPU (the machine is shared, CPU time is the steadier figure).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest

from cityar_testing.door_scenes import DOOR_KINDS, render_scene
from cityar_tracker.absolute_pose.door_detector import DoorDetector, DoorDetectorConfig

RESOLUTIONS = [(240, 180), (320, 240), (480, 360), (640, 480), (800, 600), (1024, 768), (1280, 960)]
THESIS_480 = "thesis (480×360, Pixel 2 XL): TP 84 %, TN 80 %, corner error 1.3 px, 215 ms"


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    inter, _ = cv2.intersectConvexConvex(a.astype(np.float32), b.astype(np.float32))
    union = cv2.contourArea(a.astype(np.float32)) + cv2.contourArea(b.astype(np.float32)) - inter
    return float(inter / union) if union > 0 else 0.0


@pytest.fixture(scope="module")
def simulated_set(tmp_path_factory: pytest.TempPathFactory, sample_citygml: Path) -> list[dict]:
    folder = os.environ.get("CITYAR_DOOR_IMAGES")
    if folder:
        root = Path(folder)
    else:
        work = tmp_path_factory.mktemp("door_images")
        cityar = Path(sys.executable).parent / "cityar"
        db = work / "lod4.sqlite"
        subprocess.run(
            [str(cityar), "import", str(sample_citygml / "lod4_building_v2.gml"), "--db", str(db)],
            check=True,
            capture_output=True,
        )
        root = work / "images"
        subprocess.run(
            [
                *(str(cityar), "simulate", str(db), "--scenario", "door-images"),
                *("--out", str(root), "--count", "80", "--door-free", "80", "--seed", "7"),
                *("--width", "1280", "--height", "960"),
            ],
            check=True,
            capture_output=True,
        )
    return load_door_images(root)


def load_door_images(root: Path) -> list[dict]:
    """A door-images folder (labels.json) as bench entries: undistorted images and truth."""
    labels = json.loads((root / "labels.json").read_text())
    k = np.array(labels["camera"]["k"], np.float64)
    dist = np.array(labels["camera"]["dist"], np.float64)
    size = (labels["width"], labels["height"])
    # The tracker detects on the undistorted image (same K), where door edges are straight.
    maps = cv2.initUndistortRectifyMap(k, dist, None, k, size, cv2.CV_32FC1)
    out = []
    for entry in labels["images"]:
        image = cv2.imread(str(root / entry["image"]), cv2.IMREAD_COLOR)
        image = cv2.remap(image, *maps, cv2.INTER_LINEAR)
        doors = [
            cv2.undistortPoints(
                np.array(d["corners"], np.float64).reshape(-1, 1, 2), k, dist, P=k
            ).reshape(-1, 2)
            for d in entry["doors"]
        ]
        visible = [np.array(d.get("corners_visible", [True] * 4), bool) for d in entry["doors"]]
        outlines = [
            cv2.undistortPoints(
                np.array(d["visible_outline"], np.float64).reshape(-1, 1, 2), k, dist, P=k
            ).reshape(-1, 2)
            if len(d.get("visible_outline", [])) >= 3
            else doors[i]
            for i, d in enumerate(entry["doors"])
        ]
        out.append(
            {
                "image": image,
                "doors": doors,
                "visible": visible,
                "outlines": outlines,
                "tags": entry["tags"],
            }
        )
    return out


@pytest.fixture(scope="module")
def synthetic_set() -> list[dict]:
    return synthetic_door_photographs()


def synthetic_door_photographs() -> list[dict]:
    """100 door_scenes images at 1280×960 (every fifth door-free) as bench entries."""
    rng = np.random.default_rng(31)
    out = []
    for i in range(100):
        kind = None if i % 5 == 0 else DOOR_KINDS[i % len(DOOR_KINDS)]
        distance = rng.uniform(3, 9)
        angle = rng.uniform(-70, 70) if i % 2 else rng.uniform(-15, 15)
        dark = i % 4 == 3
        scene = render_scene(
            rng,
            1280,
            960,
            kind=kind,
            distance_m=distance,
            angle_deg=angle,
            dark=dark,
            supersample=1,
        )
        tags = []
        if kind is not None:
            tags.append(
                ("M1" if abs(angle) < 20 else "M3")
                if distance < 5.5
                else ("M2" if abs(angle) < 20 else "M4")
            )
        tags.append("M6" if dark else "M5")
        doors = [] if scene.corners_px is None else [scene.corners_px]
        visible = [np.ones(4, bool) for _ in doors]
        out.append(
            {
                "image": scene.image,
                "doors": doors,
                "visible": visible,
                "tags": tags,
                "kind": kind or "none",
            }
        )
    return out


def _resize(
    entry: dict, size: tuple[int, int]
) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """The image at ``size``, its true door corners and the outlines of what it shows of each
    door (the corners where no outline is labelled)."""
    h, w = entry["image"].shape[:2]
    image = cv2.resize(entry["image"], size, interpolation=cv2.INTER_AREA)
    sx, sy = size[0] / w, size[1] / h

    def scaled(points: np.ndarray) -> np.ndarray:
        # Pixel centres: u' = (u + 0.5) s − 0.5.
        return (points + 0.5) * np.array([sx, sy]) - 0.5

    doors = [scaled(d) for d in entry["doors"]]
    outlines = [scaled(o) for o in entry.get("outlines", entry["doors"])]
    return image, doors, outlines


def _score(dataset: list[dict], size: tuple[int, int], config: DoorDetectorConfig) -> dict:
    detector = DoorDetector(config)
    tp = fn = tn = fp = 0
    # Detections of the doors the image shows whole (no corner hidden by a reveal), and of
    # what the image shows of each door (IoU with its visible outline).
    tp_whole = fn_whole = tp_shown = fn_shown = 0
    corner_errors: list[float] = []
    hidden_errors: list[float] = []
    wall_ms: list[float] = []
    cpu_ms: list[float] = []
    per_tag: dict[str, list[bool]] = {}
    for entry in dataset:
        image, truth, outlines = _resize(entry, size)
        c0 = time.process_time()
        result = detector.detect(image)
        cpu_ms.append(1000.0 * (time.process_time() - c0))
        wall_ms.append(result.ms)
        if not truth:
            tn += not result.doors
            fp += bool(result.doors)
            ok = not result.doors
        else:
            best = max(
                (
                    (_iou(d.corners_px, t), d.corners_px, t, v)
                    for d in result.doors
                    for t, v in zip(truth, entry["visible"], strict=True)
                ),
                default=(0.0, None, None, None),
                key=lambda x: x[0],
            )
            ok = best[0] > 0.75
            tp += ok
            fn += not ok
            shown = any(_iou(d.corners_px, o) > 0.75 for d in result.doors for o in outlines)
            tp_shown += shown
            fn_shown += not shown
            if all(v.all() for v in entry["visible"]):
                tp_whole += ok
                fn_whole += not ok
            if ok:
                errors = np.linalg.norm(best[1] - best[2], axis=1)
                corner_errors.extend(errors[best[3]])
                hidden_errors.extend(errors[~best[3]])
        for tag in entry["tags"]:
            per_tag.setdefault(tag, []).append(ok)
    e = np.array(corner_errors) if corner_errors else np.array([np.nan])
    hidden = np.array(hidden_errors) if hidden_errors else np.array([np.nan])
    return {
        "tp": tp,
        "fn": fn,
        "tn": tn,
        "fp": fp,
        "tp_whole": tp_whole,
        "fn_whole": fn_whole,
        "tp_shown": tp_shown,
        "fn_shown": fn_shown,
        "corner_median": float(np.median(e)),
        "corner_mean": float(np.mean(e)),
        "corner_p90": float(np.percentile(e, 90)),
        "hidden_median": float(np.median(hidden)),
        "hidden_count": len(hidden_errors),
        "wall_median": float(np.median(wall_ms)),
        "wall_p90": float(np.percentile(wall_ms, 90)),
        "cpu_median": float(np.median(cpu_ms)),
        "per_tag": {k: (sum(v), len(v)) for k, v in sorted(per_tag.items())},
    }


def _rate(a: int, b: int) -> str:
    return f"{100.0 * a / max(a + b, 1):5.1f} %"


def _print_table(name: str, dataset: list[dict], config: DoorDetectorConfig) -> None:
    print(f"\n== {name}: {len(dataset)} images ({sum(not d['doors'] for d in dataset)} door-free)")
    print(
        "resolution | TP      TN      | TP FN TN FP     | TP whole | TP shown | corner px med/mean/p90 | "
        "ms wall med/p90 | ms CPU med | hidden corners n, px med"
    )
    results = {}
    for size in RESOLUTIONS:
        r = results[size] = _score(dataset, size, config)
        print(
            f"{size[0]:>4}×{size[1]:<5} | {_rate(r['tp'], r['fn'])} {_rate(r['tn'], r['fp'])} | "
            f"{r['tp']:>2} {r['fn']:>2} {r['tn']:>2} {r['fp']:>2}     | "
            f"{_rate(r['tp_whole'], r['fn_whole'])}  | {_rate(r['tp_shown'], r['fn_shown'])}  | "
            f"{r['corner_median']:5.2f} {r['corner_mean']:5.2f} {r['corner_p90']:6.2f}     | "
            f"{r['wall_median']:6.1f} {r['wall_p90']:6.1f}   | {r['cpu_median']:6.1f}     | "
            f"{r['hidden_count']:>3} {r['hidden_median']:6.2f}"
        )
    for size in [(480, 360), (640, 480)]:
        r = results[size]
        tags = "  ".join(f"{k} {a}/{n}" for k, (a, n) in r["per_tag"].items())
        print(f"by case at {size[0]}×{size[1]} (correct/all): {tags}")
    print(THESIS_480)


@pytest.mark.timeout(1800)
def test_detector_bench(simulated_set: list[dict], synthetic_set: list[dict]) -> None:
    cv2.setNumThreads(1)
    config = DoorDetectorConfig()
    _print_table("simulator door-images", simulated_set, config)
    _print_table("synthetic door photographs", synthetic_set, config)
    # The learned stage was trained on other seeds of the same simulator and generator: the
    # edge stage alone is the figure it is compared with.
    edges = DoorDetectorConfig(door_net=False)
    _print_table("simulator door-images, edge stage alone", simulated_set, edges)
    _print_table("synthetic door photographs, edge stage alone", synthetic_set, edges)

    print("\n== working resolution (the detector's downsampling), 640×480 input")
    print("working px | set        | TP      TN      | corner px med | ms wall med | ms CPU med")
    for working in (240, 320, 480, 640):
        cfg = DoorDetectorConfig(working_max_side_px=working)
        for name, dataset in (("simulated", simulated_set), ("synthetic", synthetic_set)):
            r = _score(dataset, (640, 480), cfg)
            print(
                f"{working:>10} | {name:<10} | {_rate(r['tp'], r['fn'])} {_rate(r['tn'], r['fp'])} "
                f"| {r['corner_median']:13.2f} | {r['wall_median']:11.1f} | {r['cpu_median']:9.1f}"
            )

    image, _, _ = _resize(simulated_set[0], (1280, 960))
    detector = DoorDetector(config)
    detector.detect(image)
    tracemalloc.start()
    detector.detect(image)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print(f"\nmemory: peak Python allocations per 1280×960 detection {peak / 2**20:.1f} MiB")
