"""`cityar detect-doors IMAGE… --json`: the door detector on image files.

One JSON line per image: ``{"image", "doors": [{"corners": [[u, v] ×4], "score"}], "ms"}``,
corners in the input image's pixels, ordered top-left, top-right, bottom-right, bottom-left.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2

from cityar_tracker.absolute_pose.door_detector import DoorDetector, DoorDetectorConfig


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
        "--min-score", type=float, default=DoorDetectorConfig().min_score, help="score threshold"
    )


def run(args: argparse.Namespace) -> int:
    detector = DoorDetector(
        DoorDetectorConfig(working_max_side_px=args.working_size, min_score=args.min_score)
    )
    failed = 0
    for path in args.images:
        image = cv2.imread(path, cv2.IMREAD_COLOR) if Path(path).is_file() else None
        if image is None:
            print(f"{path}: cannot read as an image (missing or not jpeg/png/…)", file=sys.stderr)
            failed += 1
            continue
        result = detector.detect(image)
        doors = [
            {
                "corners": [[round(float(u), 3), round(float(v), 3)] for u, v in d.corners_px],
                "score": round(d.score, 4),
            }
            for d in result.doors
        ]
        if args.json:
            print(json.dumps({"image": path, "doors": doors, "ms": round(result.ms, 3)}))
        else:
            print(f"{path}: {len(doors)} door(s) in {result.ms:.1f} ms")
            for d in doors:
                print(f"  score {d['score']:.2f} corners {d['corners']}")
    return 1 if failed else 0
