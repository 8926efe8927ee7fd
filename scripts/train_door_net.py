"""Train the learned door stage (issue #21): a small fully convolutional network that marks
where room doors are in a photo and regresses each door's box, exported to ONNX for OpenCV's
DNN module (:mod:`cityar_tracker.absolute_pose.door_net` runs it; no torch at run time).

Run by ``make train-door-net`` (its own virtual environment, ``scripts/door_net_requirements.txt``;
never part of ``make setup``). Reproducible: seeded, single-threaded data order, CPU only.

Data: the labelled photographs in ``$CITYAR_DOOR_PHOTOS`` (``images/*.jpg`` with YOLO
``labels/<stem>.txt``: class 0 door, 2 cabinet door, 3 refrigerator door; handles ignored)
and, optionally, the simulator's ``door-images`` folders (``--sim DIR``, ``labels.json``).
The photos' licence keeps them out of the repository; the weights trained on them are ours.

Outputs, in ``--out`` (default ``build/door_net``):
- ``fold{k}.onnx`` for k < ``--folds`` (each trained without the photos of fold k) and
  ``folds.json`` (photo stem → fold): ``bench_real_door_photos`` scores every photo with the
  model that never saw it, so the figure it prints is a held-out one;
- ``door_net.onnx`` trained on everything, which ``--install`` copies into the package.

The network's contract (input and output layout) is :mod:`cityar_tracker.absolute_pose.door_net`'s
docstring; its INPUT_PX, STRIDE and letterbox are imported from there.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

ROOT = Path(__file__).resolve().parents[1]
# The contract (input size, grid, letterbox) comes from the run-time module itself; the training
# environment has OpenCV and numpy but not the project's packages.
sys.path.insert(0, str(ROOT / "src/cityar_tracker"))
from cityar_tracker.absolute_pose.door_net import DEFAULT_WEIGHTS, INPUT_PX, STRIDE, letterbox  # noqa: E402

sys.path.insert(0, str(ROOT / "test"))
from cityar_testing.door_photos import parse_yolo_labels  # noqa: E402
from cityar_testing.door_scenes import DOOR_KINDS, render_scene  # noqa: E402

GRID = INPUT_PX // STRIDE
# Photos are kept in memory at this longer side: augmentation crops from it.
CACHE_SIDE_PX = 448
DOOR, OTHER = 0, 1
LABEL_CLASSES = {0: DOOR, 2: OTHER, 3: OTHER}


@dataclass
class Sample:
    """One training image (BGR uint8, longer side ≤ CACHE_SIDE_PX) and its boxes
    (N×5: class, x0, y0, x1, y1 relative to the image)."""

    stem: str
    image: np.ndarray
    boxes: np.ndarray


def load_photos(folder: Path) -> list[Sample]:
    out = []
    for path in sorted((folder / "images").glob("*.jpg")):
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            print(f"skipped unreadable {path}", file=sys.stderr)
            continue
        label = folder / "labels" / f"{path.stem}.txt"
        labels = parse_yolo_labels(label.read_text()) if label.exists() else []
        rows = [[LABEL_CLASSES[lb.cls], *lb.box] for lb in labels if lb.cls in LABEL_CLASSES]
        out.append(Sample(path.stem, _cached(image), np.array(rows, np.float32).reshape(-1, 5)))
    return out


def load_simulated(folder: Path) -> list[Sample]:
    """A ``cityar simulate --scenario door-images`` folder: each door's visible outline
    (``visible_outline``, else its corners; px of the image as written) becomes a door box."""
    labels = json.loads((folder / "labels.json").read_text())
    out = []
    for entry in labels["images"]:
        image = cv2.imread(str(folder / entry["image"]), cv2.IMREAD_COLOR)
        if image is None:
            continue
        h, w = image.shape[:2]
        rows = []
        for door in entry.get("doors", []):
            pts = np.array(door.get("visible_outline") or door["corners"], np.float32).reshape(
                -1, 2
            )
            x0, y0 = (pts.min(axis=0) + 0.5) / (w, h)
            x1, y1 = (pts.max(axis=0) + 0.5) / (w, h)
            rows.append([DOOR, x0, y0, x1, y1])
        out.append(
            Sample(
                f"sim:{folder.name}/{entry['image']}",
                _cached(image),
                _clip(np.array(rows, np.float32).reshape(-1, 5)),
            )
        )
    return out


def render_scenes(count: int, seed: int) -> list[Sample]:
    """``count`` of the project's synthetic door photographs (cityar_testing.door_scenes: every
    door kind, 3-9 m, up to 60°, a fifth dark; one in five door-free), from a random stream of
    their own (the tests draw theirs from other seeds)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        kind = None if i % 5 == 4 else DOOR_KINDS[int(rng.integers(len(DOOR_KINDS)))]
        scene = render_scene(
            rng,
            kind=kind,
            distance_m=float(rng.uniform(3, 9)),
            angle_deg=float(rng.uniform(-60, 60)),
            dark=bool(rng.random() < 0.2),
        )
        rows = []
        if scene.corners_px is not None:
            h, w = scene.image.shape[:2]
            x0, y0 = (scene.corners_px.min(axis=0) + 0.5) / (w, h)
            x1, y1 = (scene.corners_px.max(axis=0) + 0.5) / (w, h)
            rows.append([DOOR, x0, y0, x1, y1])
        out.append(
            Sample(f"scene:{i}", scene.image, _clip(np.array(rows, np.float32).reshape(-1, 5)))
        )
    return out


def _cached(image: np.ndarray) -> np.ndarray:
    scale = min(1.0, CACHE_SIDE_PX / max(image.shape[:2]))
    if scale < 1.0:
        size = (round(image.shape[1] * scale), round(image.shape[0] * scale))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    return image


def _clip(boxes: np.ndarray) -> np.ndarray:
    boxes[:, 1:] = np.clip(boxes[:, 1:], 0.0, 1.0)
    return boxes


def fold_of(stem: str, folds: int) -> int:
    """A photo's fold, from its name only (stable across machines and runs)."""
    return int(hashlib.sha1(stem.encode()).hexdigest(), 16) % folds


def augment(sample: Sample, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random crop (40–100 % of each side, doors cut by it stay doors: photos cut doors too),
    flip, colour, grey, blur and noise; returns the letterboxed input and its boxes in input
    pixels (N×5)."""
    image, boxes = sample.image, sample.boxes.copy()
    h, w = image.shape[:2]
    cw = int(w * rng.uniform(0.5, 1.0)) if rng.random() < 0.7 else w
    ch = int(h * rng.uniform(0.5, 1.0)) if rng.random() < 0.7 else h
    x0 = int(rng.integers(0, w - cw + 1))
    y0 = int(rng.integers(0, h - ch + 1))
    crop = image[y0 : y0 + ch, x0 : x0 + cw]
    px = boxes[:, 1:] * (w, h, w, h) - (x0, y0, x0, y0)
    px = np.clip(px, 0, (cw, ch, cw, ch))
    keep_area = (px[:, 2] - px[:, 0]) * (px[:, 3] - px[:, 1])
    full_area = (boxes[:, 3] - boxes[:, 1]) * (boxes[:, 4] - boxes[:, 2]) * w * h
    # A door cropped to a sliver is neither shown nor hidden: dropped from the targets.
    kept = keep_area > 0.25 * np.maximum(full_area, 1e-6)
    boxes = np.concatenate([boxes[kept, :1], px[kept]], axis=1)
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
        boxes[:, [1, 3]] = cw - boxes[:, [3, 1]]
    crop = np.ascontiguousarray(crop)
    hsv = cv2.cvtColor(crop, cv2.COLOR_BGR2HSV).astype(np.float32)
    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-10, 10)) % 180
    hsv[..., 1] *= rng.uniform(0.6, 1.4)
    hsv[..., 2] = hsv[..., 2] * rng.uniform(0.5, 1.5) + rng.uniform(-30, 30)
    crop = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2BGR)
    if rng.random() < 0.2:
        crop = cv2.cvtColor(cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
    if rng.random() < 0.2:
        crop = cv2.GaussianBlur(crop, (0, 0), rng.uniform(0.5, 1.5))
    boxed, scale, ox, oy = letterbox(crop)
    if rng.random() < 0.3:
        noise = rng.normal(0, rng.uniform(2, 8), boxed.shape)
        boxed = np.clip(boxed + noise, 0, 255).astype(np.uint8)
    boxes[:, 1:] = boxes[:, 1:] * scale + (ox, oy, ox, oy)
    return boxed, boxes


def targets(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per grid cell: the class masks (2×G×G) and the door box's distances from the cell
    centre to its left, top, right, bottom side (4×G×G, relative to INPUT_PX; the smallest
    door holding the cell centre, 0 outside doors)."""
    masks = np.zeros((2, GRID, GRID), np.float32)
    dist = np.zeros((4, GRID, GRID), np.float32)
    centres = (np.arange(GRID) + 0.5) * STRIDE
    cx, cy = np.meshgrid(centres, centres)
    area = np.full((GRID, GRID), np.inf, np.float32)
    for cls, x0, y0, x1, y1 in boxes:
        inside = (cx >= x0) & (cx <= x1) & (cy >= y0) & (cy <= y1)
        if not inside.any():
            # A door narrower than a cell still marks the cell it centres on.
            inside = np.zeros_like(inside)
            inside[
                min(GRID - 1, int((y0 + y1) / 2 / STRIDE)),
                min(GRID - 1, int((x0 + x1) / 2 / STRIDE)),
            ] = True
        masks[int(cls)][inside] = 1.0
        if int(cls) != DOOR:
            continue
        a = (x1 - x0) * (y1 - y0)
        sel = inside & (a < area)
        area[sel] = a
        for k, d in enumerate((cx - x0, cy - y0, x1 - cx, y1 - cy)):
            dist[k][sel] = np.maximum(d[sel], 0.0) / INPUT_PX
    return masks, dist


def conv(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


class DoorNet(nn.Module):
    """Five stride-2 stages (to 1/32: a door as tall as the photo fits one receptive field),
    the last two upsampled back onto the 1/8 grid; head: 2 class logits and 4 box distances."""

    def __init__(self) -> None:
        super().__init__()
        self.s1 = nn.Sequential(conv(3, 16, 2), conv(16, 24, 2), conv(24, 24))
        self.s2 = nn.Sequential(conv(24, 48, 2), conv(48, 48))
        self.s3 = nn.Sequential(conv(48, 64, 2), conv(64, 64))
        self.s4 = nn.Sequential(conv(64, 96, 2), conv(96, 96))
        self.lat2 = nn.Conv2d(48, 64, 1)
        self.lat4 = nn.Conv2d(96, 64, 1)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self.head = nn.Sequential(conv(64, 64), nn.Conv2d(64, 6, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f2 = self.s2(self.s1(x))
        f3 = self.s3(f2)
        f4 = self.s4(f3)
        top = self.up(f3 + self.up(self.lat4(f4)))
        out = self.head(top + self.lat2(f2))
        # Logits for the classes, distances in [0, 1] of INPUT_PX for the box.
        return torch.cat([out[:, :2], torch.sigmoid(out[:, 2:])], dim=1)


def to_tensor(images: list[np.ndarray]) -> torch.Tensor:
    """BGR uint8 HWC → float NCHW in [0, 1], as door_net.py feeds OpenCV (swapRB off, 1/255)."""
    return torch.from_numpy(np.stack(images).astype(np.float32) / 255.0).permute(0, 3, 1, 2)


def train(
    samples: list[Sample],
    epochs: int,
    seed: int,
    label: str,
    box_weight: float = 1.0,
    pos_weight: float = 1.0,
) -> DoorNet:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = DoorNet()
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=1e-3)
    batch = 16
    steps = epochs * max(1, len(samples) // batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=3e-3, total_steps=steps, pct_start=0.1)
    step = 0
    start = time.time()
    for epoch in range(epochs):
        order = rng.permutation(len(samples))
        total = 0.0
        total_cls = 0.0
        net.train()
        for b in range(len(samples) // batch):
            images, masks, dists = [], [], []
            for i in order[b * batch : (b + 1) * batch]:
                image, boxes = augment(samples[i], rng)
                m, d = targets(boxes)
                images.append(image)
                masks.append(m)
                dists.append(d)
            x = to_tensor(images)
            m = torch.from_numpy(np.stack(masks))
            d = torch.from_numpy(np.stack(dists))
            out = net(x)
            cls_loss = nn.functional.binary_cross_entropy_with_logits(
                out[:, :2], m, pos_weight=torch.full((1, 2, 1, 1), pos_weight)
            )
            pos = m[:, :1]
            box_loss = (torch.abs(out[:, 2:] - d) * pos).sum() / pos.sum().clamp(min=1.0)
            loss = cls_loss + box_weight * box_loss
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            step += 1
            total += float(loss)
            total_cls += float(cls_loss)
        if epoch % 10 == 0 or epoch == epochs - 1:
            n = max(1, len(samples) // batch)
            print(
                f"{label} epoch {epoch + 1}/{epochs} loss {total / n:.4f} ({time.time() - start:.0f} s)",
                flush=True,
            )
    net.eval()
    return net


def export(net: DoorNet, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(1, 3, INPUT_PX, INPUT_PX)
    torch.onnx.export(
        net, dummy, str(path), input_names=["image"], output_names=["grid"], opset_version=13
    )
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--photos", type=Path, required=True, help="folder with images/ and labels/"
    )
    parser.add_argument(
        "--sim",
        type=Path,
        action="append",
        default=[],
        help="a door-images folder, or a folder of them (repeatable)",
    )
    parser.add_argument(
        "--scenes", type=int, default=400, help="synthetic door photographs to add (default 400)"
    )
    parser.add_argument(
        "--photo-repeat",
        type=int,
        default=2,
        help="each photo counts this many times per epoch (the photos are the fewer; default 2)",
    )
    parser.add_argument("--out", type=Path, default=Path("build/door_net"))
    parser.add_argument("--folds", type=int, default=3, help="held-out models to train (0: none)")
    parser.add_argument("--epochs", type=int, default=45)
    parser.add_argument("--seed", type=int, default=21)
    parser.add_argument(
        "--install", action="store_true", help="copy door_net.onnx into the package"
    )
    args = parser.parse_args()
    torch.set_num_threads(2)
    cv2.setNumThreads(1)
    if not (args.photos / "images").is_dir():
        print(f"{args.photos} has no images/ folder", file=sys.stderr)
        return 2
    photos = load_photos(args.photos)
    sim_folders = [
        f
        for top in args.sim
        for f in ([top] if (top / "labels.json").is_file() else sorted(top.iterdir()))
    ]
    simulated = [
        s
        for folder in sim_folders
        if (folder / "labels.json").is_file()
        for s in load_simulated(folder)
    ]
    simulated += render_scenes(args.scenes, args.seed + 1000)
    print(f"{len(photos)} photos, {len(simulated)} simulated and synthetic images", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    folds = {p.stem: fold_of(p.stem, args.folds) for p in photos} if args.folds else {}
    for k in range(args.folds):
        kept = [p for p in photos if folds[p.stem] != k] * args.photo_repeat + simulated
        export(train(kept, args.epochs, args.seed, f"fold {k}"), args.out / f"fold{k}.onnx")
    (args.out / "folds.json").write_text(json.dumps(folds, indent=0, sort_keys=True))
    every = photos * args.photo_repeat + simulated
    export(train(every, args.epochs, args.seed, "all"), args.out / "door_net.onnx")
    if args.install:
        shutil.copyfile(args.out / "door_net.onnx", DEFAULT_WEIGHTS)
        print(f"installed {DEFAULT_WEIGHTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
