"""Bench: the door detector on real labelled photographs (issue #21, item 2: measurement only).

Run: ``.venv/bin/python -m pytest test/bench/bench_real_door_photos.py -s -p no:cacheprovider
-o addopts="" -o python_files="bench_*.py" --timeout 1800``. Prints tables; asserts nothing.

Photos: ``$CITYAR_DOOR_PHOTOS`` (a folder with ``images/*.jpg`` and YOLO ``labels/<stem>.txt``:
``class cx cy w h`` relative to the image; class 0 door, 1 handle, 2 cabinet door,
3 refrigerator door), e.g. the DoorDetect dataset's 300-photo development set. Their licence
forbids copying them into the repository, so without ``CITYAR_DOOR_PHOTOS`` naming such a folder
the bench says so and skips.

Scoring (issue #21, cityar_testing.door_photos): a photo with a labelled class-0 door is a TP when
at least one returned quadrilateral's axis-aligned bounding box has IoU ≥ 0.5 with a door box; a
photo without a class-0 label is a TN when the detector returns no door. Only each door's leading
quadrilateral (``Door.corners_px``) counts, not its ``alternatives``. A photo whose detection
raised is neither TP nor TN (it counts against both rates) and is listed.

The learned stage (door_net) is trained on these very photos (``make train-door-net``), so the
default detector's rows are in-sample: not a result. The held-out figure comes from the fold
models the training leaves in ``build/door_net`` (or ``$CITYAR_DOOR_NET_FOLDS``): each photo is
scored by the model trained without it (``folds.json``), at the diagnostic resolution, with
the categories of what it misses. Without them the bench says so and prints the rest.

Rows: each photo area-downscaled (INTER_AREA) so that its longer side is 480, 640, 1024 px (a
photo already smaller is not upscaled), and at its original size; the detector's default config
(it downsamples to ``working_max_side_px`` itself and refines corners on the input image). Time:
wall and CPU (``time.process_time``) around ``detect`` only, one OpenCV thread.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import textwrap
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest

from cityar_testing.door_photos import (
    CLASS_NAMES,
    LabelBox,
    door_boxes,
    find_photo_folder,
    parse_yolo_labels,
    score_photo,
)
from cityar_tracker.absolute_pose.door_detector import (
    Door,
    DoorDetector,
    DoorDetectorConfig,
    _with_regions,
)
from cityar_tracker.absolute_pose.door_net import DoorNet, DoorRegion

# Longer side of each row, px; None: the original photo.
SIDES: tuple[int | None, ...] = (480, 640, 1024, None)
# The diagnostics (which test loses the doors, what the misses are) run at one row: the issue's
# target resolution.
DIAGNOSTIC_SIDE = 1024
THESIS = "thesis (Pixel 2 XL, 480×360): TP 84 %, TN 80 %, 215 ms per image"
TARGETS = "issue #21 targets: TP ≥ 90 %, TN ≥ 90 %, ≤ 20 ms per 1024-px photo on one core"
# Border contact of a label box (relative): the door is cut by the image there.
CUT = 0.02
FOLDS_ENV = "CITYAR_DOOR_NET_FOLDS"
DEFAULT_FOLDS = Path(__file__).resolve().parents[2] / "build" / "door_net"
# The combination's threshold for the network's box alone, swept on the held-out photos.
BOX_ALONE_SCORES = (0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 1.01)


def _held_out_detectors(config: DoorDetectorConfig) -> tuple[dict[str, DoorDetector], Path]:
    """Photo stem → the detector whose network never saw that photo, from the training's fold
    models (empty where there are none), and the folder they came from."""
    folder = Path(os.environ.get(FOLDS_ENV, DEFAULT_FOLDS))
    index = folder / "folds.json"
    if not index.is_file():
        return {}, folder
    folds = json.loads(index.read_text())
    detectors = {
        k: DoorDetector(
            dataclasses.replace(
                config,
                door_net_config=dataclasses.replace(
                    config.door_net_config, weights=folder / f"fold{k}.onnx"
                ),
            )
        )
        for k in sorted(set(folds.values()))
    }
    return {stem: detectors[k] for stem, k in folds.items()}, folder


@dataclasses.dataclass
class Photo:
    """One labelled photo: its file, all labels, the class-0 boxes (N×4, relative)."""

    stem: str
    path: Path
    labels: list[LabelBox]
    doors: np.ndarray


@dataclasses.dataclass
class Run:
    """One detection: outcome ("TP", "FN", "TN", "FP" or "error"), quads matching no door,
    wall and CPU ms (NaN after an error), the exception's type and message where it raised,
    the outcome were each door's alternatives counted too, the best IoU of a returned quad
    with a door box, and the number of doors returned."""

    outcome: str
    unmatched: int = 0
    wall_ms: float = float("nan")
    cpu_ms: float = float("nan")
    error: str = ""
    message: str = ""
    with_alternatives: str = ""
    best_iou: float = 0.0
    quads: int = 0


def _load(folder: Path) -> tuple[list[Photo], list[str]]:
    """The photos in sorted file-name order, and the stems skipped for a missing label file."""
    photos, missing = [], []
    for path in sorted((folder / "images").glob("*.jpg")):
        label = folder / "labels" / f"{path.stem}.txt"
        if not label.is_file():
            missing.append(path.stem)
            continue
        labels = parse_yolo_labels(label.read_text())
        photos.append(Photo(path.stem, path, labels, door_boxes(labels)))
    return photos, missing


def _downscale(image: np.ndarray, side: int | None) -> np.ndarray:
    """``image`` area-downscaled so that its longer side is ``side`` px (unchanged where it is
    no longer than that, or for ``side`` None)."""
    h, w = image.shape[:2]
    if side is None or max(h, w) <= side:
        return image
    scale = side / max(h, w)
    return cv2.resize(image, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)


def _detect(detector: DoorDetector, image: np.ndarray, doors: np.ndarray) -> Run:
    """One scored, timed detection; an exception is caught and recorded, not raised."""
    h, w = image.shape[:2]
    c0, t0 = time.process_time(), time.perf_counter()
    try:
        result = detector.detect(image)
    except Exception as error:  # the bench goes on past a crash and counts it
        message = str(error).strip().splitlines()
        kind = type(error)
        name = (
            kind.__qualname__
            if kind.__module__ == "builtins"
            else f"{kind.__module__}.{kind.__qualname__}"
        )
        return Run("error", error=name, message=message[-1] if message else "")
    cpu = 1000.0 * (time.process_time() - c0)
    wall = 1000.0 * (time.perf_counter() - t0)
    score = score_photo(doors, [d.corners_px for d in result.doors], w, h)
    every = [q for d in result.doors for q in (d.corners_px, *d.alternatives)]
    alt = score_photo(doors, every, w, h).outcome
    return Run(
        score.outcome,
        score.unmatched_quads,
        wall,
        cpu,
        with_alternatives=alt,
        best_iou=score.best_iou,
        quads=len(result.doors),
    )


def _pct(a: int, n: int) -> str:
    return f"{100.0 * a / n:5.1f} %" if n else "    – "


def _stats(values: list[float]) -> str:
    """median / p10 / p90 of ``values``."""
    if not values:
        return "      –"
    v = np.asarray(values, np.float64)
    return f"{np.median(v):6.3f} / {np.percentile(v, 10):6.3f} / {np.percentile(v, 90):6.3f}"


def _print_label_stats(photos: list[Photo], sizes: dict[str, tuple[int, int]]) -> None:
    door_photos = [p for p in photos if len(p.doors)]
    boxes = np.concatenate([p.doors for p in door_photos]) if door_photos else np.zeros((0, 4))
    bw, bh = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    # Pixel aspect (height / width in px): a closed door seen square-on is ~2.0–2.4.
    px_aspect = [
        (b[3] - b[1]) * sizes[p.stem][1] / max((b[2] - b[0]) * sizes[p.stem][0], 1e-9)
        for p in door_photos
        for b in p.doors
    ]
    per_photo = [len(p.doors) for p in door_photos]
    print(
        f"\n== label statistics: {len(photos)} photos, {len(door_photos)} with a door "
        f"(class 0), {len(photos) - len(door_photos)} without"
    )
    print("quantity (door photos, class-0 boxes)        | median / p10 / p90")
    boxes_per_photo = f"door boxes per door photo ({sum(per_photo)} boxes)"
    print(f"{boxes_per_photo:<44} | {_stats(per_photo)}")
    print(f"box width  / image width                     | {_stats(list(bw))}")
    print(f"box height / image height                    | {_stats(list(bh))}")
    print(f"box area   / image area                      | {_stats(list(bw * bh))}")
    print(f"box height / width in px                     | {_stats(px_aspect)}")
    cut_bottom = int(np.sum(boxes[:, 3] >= 1 - CUT))
    cut_top = int(np.sum(boxes[:, 1] <= CUT))
    cut_side = int(np.sum((boxes[:, 0] <= CUT) | (boxes[:, 2] >= 1 - CUT)))
    print(
        f"door boxes reaching the image border (within {CUT:.0%}): bottom {cut_bottom}, "
        f"top {cut_top}, a side {cut_side} of {len(boxes)}"
    )
    counts = Counter(lb.cls for p in photos for lb in p.labels)
    free = [p for p in photos if not len(p.doors)]
    free_counts = Counter(lb.cls for p in free for lb in p.labels)
    print(
        "objects labelled (all photos / door-free photos): "
        + ", ".join(
            f"{CLASS_NAMES.get(c, c)} {counts[c]} / {free_counts[c]}" for c in sorted(counts)
        )
        + f"; door-free photos with no label at all: {sum(not p.labels for p in free)}"
    )
    originals = Counter(max(s) for s in sizes.values())
    larger = [s for s in originals.elements() if s > 1024]
    smaller = [s for s in originals.elements() if s < 1024]
    print(
        f"original longer side: {originals[1024]} photos 1024 px, {len(larger)} larger "
        f"({min(larger, default=0)}–{max(larger, default=0)} px), {len(smaller)} smaller "
        f"({min(smaller, default=0)}–{max(smaller, default=0)} px; not upscaled in any row)"
    )


def _row(name: str, photos: list[Photo], runs: list[Run]) -> str:
    door = [r for p, r in zip(photos, runs, strict=True) if len(p.doors)]
    free = [r for p, r in zip(photos, runs, strict=True) if not len(p.doors)]
    tp = sum(r.outcome == "TP" for r in door)
    tn = sum(r.outcome == "TN" for r in free)
    fp = sum(r.outcome == "FP" for r in free)
    fp_quads = sum(r.unmatched for r in free)
    stray = sum(r.unmatched for r in door)
    wall = [r.wall_ms for r in runs if r.outcome != "error"]
    cpu = [r.cpu_ms for r in runs if r.outcome != "error"]
    errors = Counter(r.error for r in runs if r.outcome == "error")
    err = ", ".join(f"{k}×{v}" for k, v in sorted(errors.items())) or "0"
    alt_tp = sum(r.with_alternatives == "TP" for r in door)
    wall_med, wall_p95 = (np.median(wall), np.percentile(wall, 95)) if wall else (np.nan,) * 2
    cpu_med = np.median(cpu) if cpu else np.nan
    return (
        f"{name:<10} | {len(door):>5} | {_pct(tp, len(door))} ({tp:>3}) | {len(free):>5} | "
        f"{_pct(tn, len(free))} ({tn:>3}) | {fp:>5} | {fp_quads:>5} | {stray:>7} | "
        f"{wall_med:6.1f} | {wall_p95:6.1f} | {cpu_med:7.1f} | {_pct(alt_tp, len(door))} | {err}"
    )


HEADER = (
    "resolution | door  | TP            | door- | TN            | FP    | FP    | door-   | "
    "ms     | ms     | CPU ms  | TP incl. | errors\n"
    "           | photos|               | free  |               | photos| quads | photo   | "
    "median | p95    | median  | altern.  |\n"
    "           |       |               | photos|               |       |       | unmatch.| "
    "       |        |         |          |"
)


def _side_name(side: int | None) -> str:
    return "original" if side is None else f"{side} px"


def _print_categories(photos: list[Photo], runs: list[Run], sizes: dict) -> None:
    """TP rate of the door photos by what their labels say about the door (overlapping
    categories, from the photo's largest door box), and FP rate of the door-free photos by
    what is labelled in them."""
    cats: dict[str, list[bool]] = {}
    for p, r in zip(photos, runs, strict=True):
        if not len(p.doors):
            continue
        areas = (p.doors[:, 2] - p.doors[:, 0]) * (p.doors[:, 3] - p.doors[:, 1])
        x0, y0, x1, y1 = p.doors[int(np.argmax(areas))]
        w, h = sizes[p.stem]
        aspect = (y1 - y0) * h / max((x1 - x0) * w, 1e-9)
        found = r.outcome == "TP"
        tags = []
        if y1 >= 1 - CUT:
            tags.append("bottom cut by the image (no floor line visible)")
        if y0 <= CUT:
            tags.append("top cut by the image")
        if x0 <= CUT or x1 >= 1 - CUT:
            tags.append("a side cut by the image")
        if y1 - y0 >= 0.8:
            tags.append("large in frame (box ≥ 0.8 of the image height)")
        if y1 - y0 < 0.3:
            tags.append("small in frame (box < 0.3 of the image height)")
        if aspect < 1.6:
            tags.append("wide box (height/width < 1.6 px: open, oblique or double)")
        if aspect > 3.5:
            tags.append("narrow box (height/width > 3.5 px: steep angle or a leaf's edge)")
        if len(p.doors) > 1:
            tags.append("several doors labelled")
        if not tags:
            tags.append("whole door, 0.3–0.8 of the height, height/width 1.6–3.5")
        for tag in tags:
            cats.setdefault(tag, []).append(found)
    print(f"{'door photos by label (categories overlap)':<66} |   n | TP   | TP %")
    for tag, found in sorted(cats.items(), key=lambda kv: -len(kv[1])):
        print(f"{tag:<66} | {len(found):>3} | {sum(found):>4} | {_pct(sum(found), len(found))}")
    print(f"{'by source (SOURCES.md; told apart by file name)':<66} |   n | TP   | TP %")
    for source, names in (
        ("MCIndoor20000 (DOR_*: indoor doors, a phone's view)", lambda stem: stem[:4] == "DOR_"),
        ("Open Images (other names: all kinds of scenes)", lambda stem: stem[:4] != "DOR_"),
    ):
        found = [
            r.outcome == "TP"
            for p, r in zip(photos, runs, strict=True)
            if len(p.doors) and names(p.stem)
        ]
        print(f"{source:<66} | {len(found):>3} | {sum(found):>4} | {_pct(sum(found), len(found))}")
    misses = [r for p, r in zip(photos, runs, strict=True) if len(p.doors) and r.outcome == "FN"]
    none = sum(r.quads == 0 for r in misses)
    near = sum(r.quads > 0 and r.best_iou >= 0.1 for r in misses)
    print(
        f"missed door photos ({len(misses)}): no quad returned {none}, quads only off the doors "
        f"(IoU < 0.1) {len(misses) - none - near}, a quad partly on a door (0.1 ≤ IoU < 0.5) {near}"
    )
    free: dict[str, list[bool]] = {}
    for p, r in zip(photos, runs, strict=True):
        if len(p.doors):
            continue
        classes = {lb.cls for lb in p.labels}
        tag = (
            "refrigerator door labelled"
            if 3 in classes
            else "cabinet door labelled"
            if 2 in classes
            else "handles only"
            if classes
            else "nothing labelled"
        )
        free.setdefault(tag, []).append(r.outcome == "FP")
    print(f"{'door-free photos by what is labelled':<66} |   n | FP   | FP %")
    for tag, fp in sorted(free.items(), key=lambda kv: -len(kv[1])):
        print(f"{tag:<66} | {len(fp):>3} | {sum(fp):>4} | {_pct(sum(fp), len(fp))}")


def _print_box_alone_sweep(
    inputs: list[tuple[Photo, list[Door], list[DoorRegion], tuple[int, int]]],
    folds: dict[str, int],
    confirm_iou: float,
) -> None:
    """Held-out TP / TN per fold by the combination's box-alone threshold, and each fold at
    the threshold chosen on the other folds (the highest TP whose TN there reaches 90 %):
    a choice that never saw the photos it is scored on."""
    # (fold, threshold) -> [tp, doors, tn, free]
    counts: dict[tuple[int, float], list[int]] = {}
    for photo, edge_doors, regions, (w, h) in inputs:
        fold = folds[photo.stem]
        for t in BOX_ALONE_SCORES:
            doors = _with_regions(edge_doors, regions, confirm_iou, t)
            outcome = score_photo(photo.doors, [d.corners_px for d in doors], w, h).outcome
            c = counts.setdefault((fold, t), [0, 0, 0, 0])
            c[0] += outcome == "TP"
            c[1] += bool(len(photo.doors))
            c[2] += outcome == "TN"
            c[3] += not len(photo.doors)
    fold_ids = sorted({f for f, _ in counts})
    print(f"\nheld out, by the box-alone threshold (door_net_box_min_score; confirm {confirm_iou})")
    print("threshold | " + " | ".join(f"fold {k} TP / TN   " for k in fold_ids) + " | all")
    for t in BOX_ALONE_SCORES:
        cells = [counts[(k, t)] for k in fold_ids]
        every = np.sum(cells, axis=0)
        print(
            f"{t:9.2f} | "
            + " | ".join(f"{_pct(c[0], c[1])} / {_pct(c[2], c[3])}" for c in cells)
            + f" | {_pct(every[0], every[1])} / {_pct(every[2], every[3])}"
        )
    chosen = np.zeros(4, int)
    for k in fold_ids:
        others = {
            t: np.sum([counts[(j, t)] for j in fold_ids if j != k], axis=0)
            for t in BOX_ALONE_SCORES
        }
        passing = [t for t, c in others.items() if c[2] >= 0.9 * c[3]] or [
            max(others, key=lambda t: others[t][2])
        ]
        best = max(passing, key=lambda t: (others[t][0], others[t][2]))
        c = counts[(k, best)]
        chosen += c
        print(
            f"fold {k} at {best:.2f} (chosen on the others): {_pct(c[0], c[1])} / {_pct(c[2], c[3])}"
        )
    print(
        f"the three folds, each at the threshold chosen on the others: "
        f"{_pct(chosen[0], chosen[1])} / {_pct(chosen[2], chosen[3])}"
    )


def test_real_door_photos_bench() -> None:
    folder = find_photo_folder()
    if folder is None:
        message = (
            "real door photos absent: set CITYAR_DOOR_PHOTOS to a folder with images/*.jpg and "
            "YOLO labels/*.txt"
        )
        print(f"\n{message}")
        pytest.skip(message)
    photos, missing = _load(folder)
    threads = cv2.getNumThreads()
    # One thread: the tracker detects on one core beside the rest of the pipeline, and the
    # issue's time target is per core.
    cv2.setNumThreads(1)
    try:
        _run(folder, photos, missing)
    finally:
        cv2.setNumThreads(threads)


def _run(folder: Path, photos: list[Photo], missing: list[str]) -> None:
    config = DoorDetectorConfig()
    detector = DoorDetector(config)
    print(f"\n== real door photos: {folder} ({len(photos)} photos, sorted by file name)")
    if missing:
        print(f"skipped for a missing label file: {', '.join(missing)}")
    print("cv2.setNumThreads(1) for the run; times around detect() only (decoding and scaling out)")
    fields = ", ".join(f"{f.name}={getattr(config, f.name)}" for f in dataclasses.fields(config))
    print("detector config: DoorDetectorConfig() defaults:")
    print(textwrap.indent(textwrap.fill(fields, 96), "  "))
    print(
        f"  (it area-downscales every input to {config.working_max_side_px} px longer side for "
        "detection; refinement and the tests after it run on the input image)"
    )

    runs: dict[int | None, list[Run]] = {side: [] for side in SIDES}
    classical = dataclasses.replace(config, door_net=False)
    tests_off = dataclasses.replace(
        classical,
        floor_line=False,
        min_metric_aspect=0.0,
        max_metric_aspect=float("inf"),
        eye_level_share=(-float("inf"), float("inf")),
    )
    variants = {
        "edges only (the learned stage off)": classical,
        "edges only, floor-line test off": dataclasses.replace(classical, floor_line=False),
        "edges only, floor-line and world-shape tests off": tests_off,
        "edges only, tests off, thresholds relaxed (score 0.3, fills 0.5/0.3/0)": dataclasses.replace(
            tests_off,
            min_score=0.3,
            min_post_fill=0.5,
            min_top_fill=0.3,
            min_bottom_fill=0.0,
        ),
        "edges only, working_max_side_px=640": dataclasses.replace(
            classical, working_max_side_px=640
        ),
    }
    variant_runs: dict[str, list[Run]] = {name: [] for name in variants}
    variant_detectors = {name: DoorDetector(cfg) for name, cfg in variants.items()}
    held_out, folds_folder = _held_out_detectors(config)
    held_out_runs: list[Run] = []
    # What the sweep needs per held-out photo: the edges' doors (before any region's say), the
    # fold network's regions, the photo's fold and size.
    edge_detector = DoorDetector(classical)
    nets = {
        weights: DoorNet(dataclasses.replace(config.door_net_config, weights=weights))
        for weights in {d.config.door_net_config.weights for d in held_out.values()}
    }
    fold_nets = {stem: nets[d.config.door_net_config.weights] for stem, d in held_out.items()}
    sweep_inputs: list[tuple[Photo, list[Door], list[DoorRegion], tuple[int, int]]] = []
    sizes: dict[str, tuple[int, int]] = {}
    started = time.perf_counter()
    warmed = False
    for photo in photos:
        image = cv2.imread(str(photo.path), cv2.IMREAD_COLOR)
        if image is None:
            raise FileNotFoundError(f"cannot read {photo.path}")
        sizes[photo.stem] = (image.shape[1], image.shape[0])
        if not warmed:
            # The first call pays for allocations, not a photo's time; a crash here is left to
            # the timed run to record.
            with contextlib.suppress(Exception):
                detector.detect(_downscale(image, 640))
            warmed = True
        for side in SIDES:
            scaled = _downscale(image, side)
            runs[side].append(_detect(detector, scaled, photo.doors))
            if side == DIAGNOSTIC_SIDE:
                for name, variant in variant_detectors.items():
                    variant_runs[name].append(_detect(variant, scaled, photo.doors))
                if photo.stem in held_out:
                    held_out_runs.append(_detect(held_out[photo.stem], scaled, photo.doors))
                    sweep_inputs.append(
                        (
                            photo,
                            edge_detector.detect(scaled).doors,
                            fold_nets[photo.stem].regions(scaled),
                            (scaled.shape[1], scaled.shape[0]),
                        )
                    )
    elapsed = time.perf_counter() - started

    _print_label_stats(photos, sizes)
    print("\n== detection by resolution (longer side; door photos' TP, door-free photos' TN)")
    print(HEADER)
    for side in SIDES:
        print(_row(_side_name(side), photos, runs[side]))
    print(
        "FP quads: quads returned on door-free photos; door-photo unmatched: quads on door "
        "photos matching no door (IoU < 0.5); TP incl. altern.: a door's alternatives count too"
    )
    print(THESIS)
    print(TARGETS)
    every_run = [(_side_name(side), rs) for side, rs in runs.items()] + [
        (f"{_side_name(DIAGNOSTIC_SIDE)} [{name}]", rs) for name, rs in variant_runs.items()
    ]
    crashed = [
        (photo.stem, where, run)
        for where, rs in every_run
        for photo, run in zip(photos, rs, strict=True)
        if run.outcome == "error"
    ]
    if crashed:
        print(f"photos whose detection raised ({len(crashed)}, config variants below included):")
        for stem, side, run in crashed:
            print(f"  {stem} at {side}: {run.error}: {run.message[:120]}")
    else:
        print("photos whose detection raised: none")

    print(f"\n== which test loses the doors: config variants at {_side_name(DIAGNOSTIC_SIDE)}")
    print(HEADER)
    print(_row("default", photos, runs[DIAGNOSTIC_SIDE]))
    for name, vr in variant_runs.items():
        print(_row("variant", photos, vr) + f"   [{name}]")
    print(f"\n== what the misses are, at {_side_name(DIAGNOSTIC_SIDE)}, default config")
    _print_categories(photos, runs[DIAGNOSTIC_SIDE], sizes)
    scored = [p for p in photos if p.stem in held_out]
    if len(scored) == len(photos):
        print(
            f"\n== HELD OUT: each photo scored by the fold model that never saw it "
            f"({folds_folder}), at {_side_name(DIAGNOSTIC_SIDE)}; the rows above are in-sample"
        )
        print(HEADER)
        print(_row("held out", photos, held_out_runs))
        _print_categories(photos, held_out_runs, sizes)
        _print_box_alone_sweep(
            sweep_inputs,
            json.loads((folds_folder / "folds.json").read_text()),
            config.door_net_confirm_iou,
        )
    else:
        print(
            f"\nno held-out figure: {folds_folder} has fold models for {len(scored)} of "
            f"{len(photos)} photos (make train-door-net writes them); the rows above are "
            "in-sample for the learned stage"
        )
    print(
        f"\nbench wall time {elapsed:.0f} s ({len(photos)} photos, {len(SIDES)} sizes + variants)"
    )
