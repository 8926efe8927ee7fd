"""`cityar detect-doors IMAGE… --json`: the door detector on image files.

One JSON line per image: ``{"image", "doors": [{"corners": [[u, v] ×4], "score", "from_edges"}],
"ms"}``, corners in the input image's pixels, ordered top-left, top-right, bottom-right,
bottom-left; ``from_edges`` false for a door only the learned stage saw (its box: where the
door is, not its corners). An
image that cannot be read or detected in gets ``{"image", "error"}`` and the batch goes on (exit
status 1 at the end when any did).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2

from cityar_tracker.absolute_pose.door_detector import (
    DetectionResult,
    DoorDetector,
    DoorDetectorConfig,
)
from cityar_tracker.errors import TrackerError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("images", nargs="+", metavar="IMAGE", help="image files (jpeg, png, …)")
    parser.add_argument("--json", action="store_true", help="one JSON line per image")
    parser.add_argument(
        "--working-size",
        type=int,
        default=DoorDetectorConfig().working_max_side_px,
        help="longer side (px) the image is downsampled to for detection (default %(default)s)",
    )
    parser.add_argument(
        "--min-score",
        type=float,
        default=DoorDetectorConfig().min_score,
        help="score threshold of the edge stage (default %(default)s)",
    )
    parser.add_argument(
        "--edges-only",
        action="store_true",
        help="the edge stage alone, without the learned stage's confirmation and boxes",
    )


def run(args: argparse.Namespace) -> int:
    detector = DoorDetector(
        DoorDetectorConfig(
            working_max_side_px=args.working_size,
            min_score=args.min_score,
            door_net=not args.edges_only,
        )
    )
    failed = 0
    for path in args.images:
        try:
            result = _detect(detector, path)
        # One unreadable or hostile file must not lose the rest of a batch: its error is
        # reported in its own line, whatever raised it.
        except Exception as err:
            failed += 1
            message = str(err).strip().splitlines()[-1] if str(err).strip() else repr(err)
            if args.json:
                print(json.dumps({"image": path, "error": message}), flush=True)
            else:
                print(f"{path}: {message}", file=sys.stderr)
            continue
        doors = [
            {
                "corners": [[round(float(u), 3), round(float(v), 3)] for u, v in d.corners_px],
                "score": round(d.score, 4),
                "from_edges": d.from_edges,
            }
            for d in result.doors
        ]
        if args.json:
            print(
                json.dumps({"image": path, "doors": doors, "ms": round(result.ms, 3)}), flush=True
            )
        else:
            print(f"{path}: {len(doors)} door(s) in {result.ms:.1f} ms")
            for d in doors:
                print(f"  score {d['score']:.2f} corners {d['corners']}")
    if failed:
        print(f"cityar detect-doors: {failed} of {len(args.images)} images failed", file=sys.stderr)
    return 1 if failed else 0


def _detect(detector: DoorDetector, path: str) -> DetectionResult:
    if not Path(path).is_file():
        raise TrackerError("no such file")
    # Colour, grey and alpha files alike come as BGR; a file OpenCV cannot decode gives None.
    image = cv2.imread(path, cv2.IMREAD_COLOR)
    if image is None:
        raise TrackerError("cannot read as an image (not jpeg/png/… or too large to decode)")
    return detector.detect(image)
