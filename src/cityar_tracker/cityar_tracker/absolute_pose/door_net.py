"""The learned door stage (issue #21): where the room doors are in a photo, by a small fully
convolutional network run with OpenCV's DNN module (no other run-time dependency, no download).

The network is EfficientNet-Lite0's stem and first fifteen blocks (ImageNet weights,
Apache-2.0), frozen, read at 1/16 and 1/32 of the input, under a head trained by ``make
train-door-net`` (``scripts/train_door_net.py``) on labelled real photographs and the
simulator's door images; both are one graph in ``door_net.onnx`` beside this module (about
10 MB): trained from scratch on a few hundred photos, a network learned next to nothing
(docs/RESULTS.md). The classical
detector (:mod:`cityar_tracker.absolute_pose.door_detector`) finds doors by their edges, which
real photos often do not show whole (a door cut by the image, open, double, glazed, in
clutter), and cannot tell a cupboard's edges from a door's. The network looks at the whole
image instead.

Contract (what the training script must produce):
- input ``1×3×INPUT_PX×INPUT_PX`` float32, BGR in [0, 1]: the image scaled to fit, keeping its
  aspect, centred on a black square (:func:`letterbox`);
- output ``1×6×G×G`` (G = INPUT_PX / STRIDE): per grid cell the logits of "a room door covers
  the cell centre" and "a cupboard or refrigerator door does", then the door box's distances
  from the cell centre to its left, top, right and bottom side as shares of INPUT_PX.

Decoding: cells whose door probability reaches ``cell_threshold`` each propose their box;
boxes are suppressed by IoU (non-maximum suppression), and each kept box becomes the
probability-weighted mean of the proposals that overlap it (one door is seen by many cells:
their mean is steadier than the best one alone). A region's score is its best cell's
probability.

Pixels: u right, v down, box edges (x0, y0, x1, y1) in the input image's pixels, the image's
outer edges at 0 and width/height.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

import cv2
import numpy as np

from cityar_tracker.errors import TrackerError

INPUT_PX = 192
STRIDE = 16
DEFAULT_WEIGHTS = Path(__file__).with_name("door_net.onnx")


@dataclass(frozen=True)
class DoorNetConfig:
    """Decoding thresholds: a cell proposes a box from ``cell_threshold``; a region is
    returned from ``min_score``; proposals overlapping a kept box by ``nms_iou`` are
    suppressed, and by ``merge_iou`` they are averaged into it. The detector decides what a
    region's score is enough for (``DoorDetectorConfig.door_net_box_min_score``)."""

    weights: Path = DEFAULT_WEIGHTS
    cell_threshold: float = 0.3
    min_score: float = 0.3
    nms_iou: float = 0.4
    merge_iou: float = 0.55
    max_regions: int = 4


@dataclass(frozen=True)
class DoorRegion:
    """A door region: ``box_px`` (x0, y0, x1, y1) float64 in input-image pixels (edges),
    ``score`` the network's probability in [0, 1]."""

    box_px: np.ndarray
    score: float

    def corners_px(self) -> np.ndarray:
        """The box as a door quadrilateral (4×2, pixel centres at integers, order top-left,
        top-right, bottom-right, bottom-left)."""
        x0, y0, x1, y1 = self.box_px - 0.5
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float64)


def letterbox(image: np.ndarray) -> tuple[np.ndarray, float, float, float]:
    """``image`` (H×W×3 BGR uint8) scaled into INPUT_PX² keeping its aspect (area
    interpolation), centred, padded with 0; returns (square, scale, offset_x, offset_y):
    input px = (square px - offset) / scale."""
    h, w = image.shape[:2]
    scale = INPUT_PX / max(h, w)
    nw, nh = max(1, round(w * scale)), max(1, round(h * scale))
    resized = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA)
    out = np.zeros((INPUT_PX, INPUT_PX, 3), np.uint8)
    ox, oy = (INPUT_PX - nw) // 2, (INPUT_PX - nh) // 2
    out[oy : oy + nh, ox : ox + nw] = resized
    return out, scale, float(ox), float(oy)


@cache
def _read_net(weights: Path) -> bytes:
    if not weights.is_file():
        raise TrackerError(
            f"door network weights {weights} not found: run `make train-door-net` or turn the "
            "learned stage off (DoorDetectorConfig.door_net=False)"
        )
    return weights.read_bytes()


class DoorNet:
    """Runs the network on one image at a time (an OpenCV net is not shared between threads:
    one DoorNet per thread)."""

    def __init__(self, config: DoorNetConfig | None = None) -> None:
        self.config = config or DoorNetConfig()
        model = _read_net(self.config.weights)
        try:
            self._net = cv2.dnn.readNetFromONNX(np.frombuffer(model, np.uint8))
        except cv2.error as error:
            raise TrackerError(
                f"door network {self.config.weights} is not readable: {error}"
            ) from error

    def grid(self, image: np.ndarray) -> tuple[np.ndarray, float, float, float]:
        """The raw output (6×G×G) for ``image`` (H×W grey or H×W×3 BGR uint8) and the
        letterbox's (scale, offset_x, offset_y)."""
        bgr = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image
        square, scale, ox, oy = letterbox(bgr)
        self._net.setInput(cv2.dnn.blobFromImage(square, 1.0 / 255.0))
        return self._net.forward()[0], scale, ox, oy

    def regions(self, image: np.ndarray) -> list[DoorRegion]:
        """The door regions in ``image`` (H×W grey or H×W×3 BGR uint8), best first."""
        out, scale, ox, oy = self.grid(image)
        return decode(out, scale, ox, oy, image.shape[1], image.shape[0], self.config)


def decode(
    out: np.ndarray,
    scale: float,
    ox: float,
    oy: float,
    width: int,
    height: int,
    cfg: DoorNetConfig,
) -> list[DoorRegion]:
    """Door regions from the network's output (6×G×G) for a ``width``×``height`` image
    letterboxed with (``scale``, ``ox``, ``oy``); see the module docstring."""
    prob = 1.0 / (1.0 + np.exp(-out[0]))
    rows, cols = np.nonzero(prob >= cfg.cell_threshold)
    if not len(rows):
        return []
    score = prob[rows, cols]
    # The grid's own stride: weights of another grid (an older training) still decode right.
    stride = INPUT_PX / out.shape[-1]
    cx = (cols + 0.5) * stride
    cy = (rows + 0.5) * stride
    dist = out[2:, rows, cols] * INPUT_PX
    boxes = np.stack([cx - dist[0], cy - dist[1], cx + dist[2], cy + dist[3]], axis=1)
    order = np.argsort(-score)
    boxes, score = boxes[order], score[order]
    kept: list[DoorRegion] = []
    free = np.ones(len(score), bool)
    for i in range(len(score)):
        if not free[i] or score[i] < cfg.min_score or len(kept) >= cfg.max_regions:
            continue
        iou = box_iou(boxes[i], boxes)
        free &= iou < cfg.nms_iou
        near = iou >= cfg.merge_iou
        mean = (boxes[near] * score[near, None]).sum(axis=0) / score[near].sum()
        px = (mean - (ox, oy, ox, oy)) / scale
        px = np.clip(px, 0.0, (width, height, width, height))
        if px[2] > px[0] and px[3] > px[1]:
            kept.append(DoorRegion(px.astype(np.float64), float(score[i])))
    return kept


def box_iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one box (x0, y0, x1, y1) with each of N boxes (N×4); 0 where a union is empty."""
    ix = np.clip(np.minimum(box[2], boxes[:, 2]) - np.maximum(box[0], boxes[:, 0]), 0, None)
    iy = np.clip(np.minimum(box[3], boxes[:, 3]) - np.maximum(box[1], boxes[:, 1]), 0, None)
    inter = ix * iy
    area = (box[2] - box[0]) * (box[3] - box[1])
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    return inter / np.maximum(area + areas - inter, 1e-9)
