"""Scoring the door detector on labelled real photographs (issue #21): YOLO label parsing,
axis-aligned box IoU and the per-photo TP / TN decision, and where the photos are.

Boxes are ``(x0, y0, x1, y1)`` relative to the image size (0 … 1, the image's outer edges,
u right, v down), as the labels give them; quadrilaterals are in input pixels with the centre
of the top-left pixel at (0, 0), as the detector returns them.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# The labels' classes; only class 0 is a (room) door.
DOOR_CLASS = 0
CLASS_NAMES = {0: "door", 1: "handle", 2: "cabinet door", 3: "refrigerator door"}
# issue #21: a detection matches a labelled door at this IoU of its bounding box or more.
MATCH_IOU = 0.5
PHOTOS_ENV = "CITYAR_DOOR_PHOTOS"


@dataclass(frozen=True)
class LabelBox:
    """One labelled object: its class and its box (x0, y0, x1, y1), relative to the image."""

    cls: int
    box: tuple[float, float, float, float]


@dataclass(frozen=True)
class PhotoScore:
    """The outcome of one photo.

    ``outcome``: "TP" / "FN" for a photo with a labelled door, "TN" / "FP" for one without.
    ``best_iou``: the highest IoU of any returned quadrilateral's box with any door box (0 for
    no quadrilateral or no door). ``unmatched_quads``: returned quadrilaterals whose box has
    IoU < ``MATCH_IOU`` with every door box (on a door-free photo: all of them)."""

    outcome: str
    best_iou: float
    unmatched_quads: int


def parse_yolo_labels(text: str) -> list[LabelBox]:
    """The objects of a YOLO label file (``class cx cy w h`` per line, relative to the image
    size). Boxes are clipped to the image (0 … 1); blank lines are skipped; a line that is not
    five numbers raises ValueError naming its line number."""
    out = []
    for number, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) != 5:
            raise ValueError(f"line {number}: expected 'class cx cy w h', got {line!r}")
        try:
            cls = int(fields[0])
            cx, cy, w, h = (float(f) for f in fields[1:])
        except ValueError as error:
            raise ValueError(f"line {number}: not numbers: {line!r}") from error
        if w < 0 or h < 0:
            raise ValueError(f"line {number}: negative size: {line!r}")
        box = tuple(
            float(np.clip(v, 0.0, 1.0)) for v in (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)
        )
        out.append(LabelBox(cls, box))
    return out


def door_boxes(labels: Iterable[LabelBox]) -> np.ndarray:
    """N×4 float64: the boxes (relative) of the labelled room doors (class 0) only."""
    boxes = [lb.box for lb in labels if lb.cls == DOOR_CLASS]
    return np.array(boxes, np.float64).reshape(-1, 4)


def quad_box(corners_px: np.ndarray, width: int, height: int) -> np.ndarray:
    """The axis-aligned bounding box (x0, y0, x1, y1), relative to a ``width``×``height`` px
    image, of a quadrilateral (4×2, px, pixel centres at integers). A pixel centre u is the
    relative position (u + 0.5) / width; IoU is the same in relative and pixel coordinates
    (both boxes scale alike), so the labels need no conversion."""
    q = np.asarray(corners_px, np.float64).reshape(-1, 2)
    size = np.array([width, height], np.float64)
    rel = (q + 0.5) / size
    return np.concatenate([rel.min(axis=0), rel.max(axis=0)])


def box_iou(a: Sequence[float], b: Sequence[float]) -> float:
    """Intersection over union of two boxes (x0, y0, x1, y1); 0 where the union is empty."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    area_a = max(0.0, a[2] - a[0]) * max(0.0, a[3] - a[1])
    area_b = max(0.0, b[2] - b[0]) * max(0.0, b[3] - b[1])
    union = area_a + area_b - inter
    return inter / union if union > 0 else 0.0


def score_photo(
    doors: np.ndarray,
    quads_px: Sequence[np.ndarray],
    width: int,
    height: int,
    match_iou: float = MATCH_IOU,
) -> PhotoScore:
    """issue #21's decision for one photo: ``doors`` N×4 (relative boxes of the labelled
    class-0 doors, N = 0 for a door-free photo), ``quads_px`` the detector's quadrilaterals
    (each 4×2, px of the ``width``×``height`` image it ran on).

    A photo with a door is a TP when at least one quadrilateral's bounding box has IoU ≥
    ``match_iou`` with a door box; a photo without one is a TN when no quadrilateral is
    returned."""
    doors = np.asarray(doors, np.float64).reshape(-1, 4)
    boxes = [quad_box(q, width, height) for q in quads_px]
    # Each quadrilateral's best IoU with any door (0 on a door-free photo).
    best_per_quad = np.array([max((box_iou(q, d) for d in doors), default=0.0) for q in boxes])
    unmatched = int(np.sum(best_per_quad < match_iou))
    best = float(best_per_quad.max(initial=0.0))
    if len(doors):
        return PhotoScore("TP" if best >= match_iou else "FN", best, unmatched)
    return PhotoScore("FP" if boxes else "TN", best, unmatched)


def find_photo_folder() -> Path | None:
    """``$CITYAR_DOOR_PHOTOS`` when it names a folder with ``images/`` and ``labels/``, else
    None (the photos' licence keeps them out of the repository: a user points at them)."""
    place = os.environ.get(PHOTOS_ENV)
    if not place:
        return None
    folder = Path(place)
    return folder if (folder / "images").is_dir() and (folder / "labels").is_dir() else None
