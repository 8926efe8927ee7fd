"""Door detection in a camera image after Yang & Tian, as the thesis uses it (4.3.2, 5.3).

Pipeline: downsample → Gaussian blur → Canny → contours → corners where the contour bends
(polygonal approximation of each contour: its vertices are the curvature maxima, after He & Yung)
→ the straight pieces between corners become line segments, merged along common lines → groups
of four corners formed by two vertical lines (the posts) and a top and a bottom line, tested by

- relative size (thesis eq 4.4): post lengths and door width relative to the image diagonal,
- line direction (eq 4.5): posts within a tolerance of the image vertical, top and bottom lines
  within a (perspective-wide) tolerance of the horizontal,
- parallel posts,
- fill ratio (eq 4.6): the share of each side that lies on the Canny edge map, with the edge's
  gradient across the side rather than along it,

then scored, suppressed against overlapping candidates, and refined to sub-pixel accuracy on the
full-resolution image, all quadrilaterals together (:mod:`cityar_tracker.absolute_pose.quad_refinement`: the
intensity step along each side's normal, a robust line fit per side, corners as intersections of
adjacent sides). Last, the world shape (:mod:`cityar_tracker.absolute_pose.door_shape`): a refined
quadrilateral is kept where the rectangle it images is as tall for its width as a door
(``min_metric_aspect`` … ``max_metric_aspect``, with the camera matrix given or a phone's
assumed) and, where its perspective places the horizon, where a phone's eye level crosses it
as it crosses a door (``eye_level_share``); and a door stands on the floor: its bottom line
continues beside it into the floor line, the wall's foot, at it or a plinth's height below it
(``floor_line``; a poster, a picture or a door's own glass pane has bare wall there, a
cupboard's floor line runs behind it, above its bottom). This is what tells a door from a
poster, a framed picture, a cupboard or a window pane that a Yang & Tian quadrilateral alone
does not. Edges within ``border_margin_px`` of the image border are ignored (an undistorted
image's border is the edge of its black no-data region).

Pixels: u right, v down, the centre of the top-left pixel is (0, 0), in the input image.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from cityar_tracker.absolute_pose.door_net import DoorNet, DoorNetConfig, DoorRegion, box_iou
from cityar_tracker.absolute_pose.door_shape import (
    default_camera_matrix,
    eye_level_fraction,
    metric_aspect,
)
from cityar_tracker.absolute_pose.quad_refinement import refine_quads
from cityar_tracker.errors import TrackerError

# Order of the corners everywhere: top-left, top-right, bottom-right, bottom-left (image view).
CORNER_ORDER = ("top_left", "top_right", "bottom_right", "bottom_left")
# Offsets (working px) by which a post's end is slid along the post when joining two ends.
JOIN_SLIDES_PX = (-3.0, -1.5, 0.0, 1.5, 3.0)
# Gradient directions (mod 180°) are binned this finely for the direction-aware fill ratio
# (one bit each in a uint8 map).
ORIENTATION_BINS = 8
REMAP_MAX_ROWS = 32000
# How far beyond the model doors' own height / width the shape tests reach when widened for
# them: a corner off by a pixel or two on a far door moves the measured aspect by ~10 %.
MODEL_ASPECT_SLACK = 1.15


@dataclass(frozen=True)
class DoorDetectorConfig:
    """Thresholds of the detector. Lengths relative to the working image's diagonal unless named
    ``_px`` (working-image pixels) or ``_deg`` (degrees)."""

    working_max_side_px: int = 320
    blur_sigma_px: float = 1.0
    # Canny thresholds as percentiles of the gradient magnitude, with an absolute floor so a flat
    # image yields no edges; adapts to poor light without a fixed threshold.
    canny_high_percentile: float = 88.0
    canny_low_ratio: float = 0.4
    canny_min_high: float = 20.0
    # Edges this close to the image border are dropped: an undistorted image's border is the
    # edge of the black no-data region (~2 working px for the Nexus 5), and a door whose side
    # lies on the border is not seen whole anyway.
    border_margin_px: int = 4
    polygon_epsilon_px: float = 1.5
    min_segment_px: float = 6.0
    merge_distance_px: float = 2.0
    merge_angle_deg: float = 4.0
    # Collinear pieces join across gaps up to this many px plus this share of the line's length.
    merge_gap_px: float = 4.0
    merge_gap_ratio: float = 0.1
    # Pieces at least this share of the chain's length join across gaps up to this share of it.
    bridge_min_ratio: float = 0.3
    bridge_gap_ratio: float = 0.25
    # eq 4.5: posts within this of the image vertical; top/bottom within this of the horizontal.
    post_max_tilt_deg: float = 12.0
    lintel_max_tilt_deg: float = 55.0
    posts_max_angle_diff_deg: float = 6.0
    # eq 4.4: relative sizes.
    min_post_rel: float = 0.12
    max_post_rel: float = 1.2
    min_width_rel: float = 0.03
    max_width_rel: float = 0.7
    min_aspect: float = 1.4
    max_aspect: float = 8.0
    min_post_length_ratio: float = 0.5
    # eq 4.6: fill ratios.
    fill_tolerance_px: int = 1
    min_post_fill: float = 0.75
    min_top_fill: float = 0.6
    min_bottom_fill: float = 0.25
    fill_samples: int = 40
    min_score: float = 0.62
    max_doors: int = 4
    max_alternatives: int = 4
    overlap_iou: float = 0.25
    # Sub-pixel refinement on the input image.
    refine: bool = True
    refine_search_px: float = 3.0
    refine_samples: int = 32
    # World shape (door_shape). Focal length / larger image side where no camera matrix is
    # given (phones: 26-30 mm equivalent, 0.75-0.9; the door-images figures move by one image
    # over 0.75-0.95). A door leaf or frame is 2.0-2.2 m tall and 0.6-1.3 m wide: 1.55-3.7,
    # widened to 1.5-4.0 for a focal length off by a third at 70° (a wide-angle or a zoomed
    # photo). A phone held upright at 1.2-1.7 m has its eye level 0.5-0.86 up a 2.0-2.4 m
    # door's posts; allowed up to the door's top (1.0): walking up to a door the shares
    # measured 0.92-1.0 (corner noise, a frame cut by the image), and at 0.9 the shipped door
    # approach lost its last 2 s of fixes — worth more than door-images' TN (85 -> 82.5 %);
    # the association still rejects a poster against the model. The test needs the top and
    # bottom lines to converge by this angle.
    focal_rel: float = 0.85
    min_metric_aspect: float = 1.5
    max_metric_aspect: float = 4.0
    eye_level_share: tuple[float, float] = (0.5, 1.0)
    eye_level_min_convergence_deg: float = 3.0
    # Standing on the floor (_stands_on_floor): a door's bottom continues into the floor line
    # beside it (the wall's foot: at the bottom line indoors, a recess's threshold within 0.05
    # of the posts; outside up to a plinth or step below it, 0.3 of the posts, where the line
    # also runs on under the door); a poster or picture has bare wall there, a cupboard's
    # front stands in front of the wall, its floor line above its bottom. The line is looked
    # for over 0.1-0.6 of the door's width beyond each bottom corner (past a casing, short of
    # the next piece of furniture), on one side at least (a door next to a room's corner);
    # where the image does not show the bottom line's continuation (a close-up, a door cut by
    # the border) the test does not apply. Door-images at 640×480: TN 87.5 -> 98.8 %, no door
    # lost.
    floor_line: bool = True
    floor_line_reach: tuple[float, float] = (0.1, 0.6)
    floor_line_below_rel: float = 0.3
    floor_line_near_rel: float = 0.05
    floor_line_min_fill: float = 0.5
    floor_line_min_inside: float = 0.5
    floor_line_samples: int = 24
    # The learned stage (door_net): a door found by its edges is kept where the network also
    # sees a door (a region of any score its config returns, 0.3 up, whose box overlaps the
    # door's by ``door_net_confirm_iou``); a region the edges do not outline is returned as
    # the network's box (``Door.from_edges`` False) from ``door_net_box_min_score``. On the
    # 300 real photos, each scored by the fold model that never saw it: TP 31.0 % / TN 90.0 %
    # (the edges alone 14.5 % / 78 %); a box alone from 0.7 and a confirmation from IoU 0.5
    # gave 37.0 % / 91.0 % there, but fired on the simulator's cupboards (its door images'
    # TN 87.5 % against 92.5 % now; docs/RESULTS.md).
    door_net: bool = True
    door_net_config: DoorNetConfig = field(default_factory=DoorNetConfig)
    door_net_confirm_iou: float = 0.3
    door_net_box_min_score: float = 0.9

    def holding(self, lowest_aspect: float, highest_aspect: float) -> DoorDetectorConfig:
        """This configuration with the world and image aspect tests widened, where needed, to
        hold doors of height / width ``lowest_aspect`` … ``highest_aspect`` (a double door
        1.8 m wide: 1.2, under the single door's 1.5), with ``MODEL_ASPECT_SLACK`` beyond."""
        low = lowest_aspect / MODEL_ASPECT_SLACK
        high = highest_aspect * MODEL_ASPECT_SLACK
        widened = self
        if low < self.min_metric_aspect:
            # The image aspect's floor keeps its ratio to the world's (a door seen from below
            # looks squatter than it is).
            widened = replace(
                widened,
                min_metric_aspect=low,
                min_aspect=low * self.min_aspect / self.min_metric_aspect,
            )
        if high > self.max_metric_aspect:
            widened = replace(widened, max_metric_aspect=high)
        return widened


@dataclass(frozen=True)
class Door:
    """A door found in an image: ``corners_px`` 4×2 float64 (input-image pixels, order
    top-left, top-right, bottom-right, bottom-left) and ``score`` in [0, 1].

    ``alternatives`` are other quadrilaterals of the same door that scored lower (a frame's
    outer edge around its leaf, a glazed leaf's pane): which of them is the model's opening is
    not decidable from the image alone, so the association tries them against the model.
    ``from_edges``: the corners are the image's edges refined to sub-pixel (a PnP target);
    False: the learned stage's axis-aligned box, good to a few per cent of the door's size
    (where a door is, not a pose)."""

    corners_px: np.ndarray
    score: float
    alternatives: tuple[np.ndarray, ...] = ()
    from_edges: bool = True


@dataclass
class DetectionResult:
    """All doors of one image, best first, and the wall-clock time the detection took (ms)."""

    doors: list[Door] = field(default_factory=list)
    ms: float = 0.0


# Below this many working pixels on either side no door can be found (the shortest post is
# ``min_post_rel`` of the diagonal and ``min_segment_px`` long at least): such an image gets no
# doors rather than OpenCV's assertions on degenerate sizes.
MIN_WORKING_SIDE_PX = 16


def as_detector_image(image: np.ndarray) -> np.ndarray:
    """``image`` as the detector takes it: H×W grey or H×W×3 BGR uint8. H×W×1 becomes H×W, an
    alpha channel (H×W×4, BGRA) is dropped; anything else raises TrackerError."""
    if image.dtype != np.uint8:
        raise TrackerError(f"door detection needs an 8-bit image, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        return image[..., 0]
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    if image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3):
        return image
    raise TrackerError(f"door detection needs a grey, BGR or BGRA image, got shape {image.shape}")


class DoorDetector:
    """Finds doors in greyscale, BGR or BGRA images (uint8) of any size. Stateless apart from
    its config."""

    def __init__(self, config: DoorDetectorConfig | None = None) -> None:
        self.config = config or DoorDetectorConfig()
        self._net = DoorNet(self.config.door_net_config) if self.config.door_net else None

    def detect(
        self,
        image: np.ndarray,
        camera_matrix: np.ndarray | None = None,
        door_aspects: tuple[float, float] | None = None,
    ) -> DetectionResult:
        """Doors in ``image`` (H×W, H×W×1, H×W×3 BGR or H×W×4 BGRA uint8), best first.
        ``camera_matrix`` (3×3, px of ``image``): the calibration where known, for the
        world-shape test; otherwise a phone's (``focal_rel``). ``door_aspects``: the lowest and
        highest height / width of the doors expected (the model's candidates), which widen the
        shape tests to hold them (:meth:`DoorDetectorConfig.holding`). TrackerError for an
        image of another type."""
        start = time.perf_counter()
        cfg = self.config if door_aspects is None else self.config.holding(*door_aspects)
        image = as_detector_image(image)
        height, width = image.shape[:2]
        scale = min(1.0, cfg.working_max_side_px / max(height, width, 1))
        working_size = (max(1, round(width * scale)), max(1, round(height * scale)))
        if min(working_size) < MIN_WORKING_SIDE_PX:
            return DetectionResult(doors=[], ms=(time.perf_counter() - start) * 1000.0)
        # Only a door some region confirms is returned: where the network sees none, the
        # edges' work would be thrown away (most of a door-free photo's time).
        regions = self._net.regions(image) if self._net is not None else None
        if regions == []:
            return DetectionResult(doors=[], ms=(time.perf_counter() - start) * 1000.0)
        small = (
            cv2.resize(image, working_size, interpolation=cv2.INTER_AREA) if scale < 1.0 else image
        )
        # The scale actually used per axis after rounding, so corners map back exactly.
        sx = small.shape[1] / width
        sy = small.shape[0] / height
        blurred = cv2.GaussianBlur(small, (0, 0), cfg.blur_sigma_px)
        edges, oriented = _canny(blurred, cfg)
        posts, lintels = _segments(edges, cfg)
        candidates = _door_candidates(posts, lintels, oriented, edges.shape, cfg)
        kept = _suppress(candidates, cfg)
        doors = []
        if kept:
            small_quads = np.array([q for c, _, alts in kept for q in (c, *alts)])
            # Working pixel centres map to input pixel centres with this half-pixel shift.
            scale_uv = np.array([sx, sy])
            quads = small_quads / scale_uv + 0.5 / scale_uv - 0.5
            if cfg.refine:
                search_px = cfg.refine_search_px / min(sx, sy)
                quads = refine_quads(image, quads, search_px, cfg.refine_samples)
            if camera_matrix is None:
                camera_matrix = default_camera_matrix(width, height, cfg.focal_rel)
            door_shaped = _door_shaped(quads, camera_matrix, cfg)
            if cfg.floor_line and door_shaped.any():
                # The refined corners in working pixels: their lines are the straighter guide.
                refined_small = (quads[door_shaped] + 0.5) * scale_uv - 0.5
                on_floor, shown = _stands_on_floor(refined_small, oriented, cfg)
                door_shaped[door_shaped] = on_floor | ~shown
            n = 0
            for _, score, alternatives_small in kept:
                count = 1 + len(alternatives_small)
                # The best door-shaped quadrilateral of the group leads it (a frame may pass
                # where its leaf's pane does not); a group with none is no door.
                group = [quads[k] for k in range(n, n + count) if door_shaped[k]]
                if group:
                    doors.append(Door(group[0], float(score), tuple(group[1:])))
                n += count
        if regions is not None:
            doors = _with_regions(
                doors,
                regions,
                cfg.door_net_confirm_iou,
                cfg.door_net_box_min_score,
            )
        return DetectionResult(doors=doors, ms=(time.perf_counter() - start) * 1000.0)


def _with_regions(
    doors: list[Door], regions: list[DoorRegion], confirm_iou: float, box_min_score: float
) -> list[Door]:
    """The doors found by their edges that a region confirms (box IoU ≥ ``confirm_iou``), best
    region first; a region of ``box_min_score`` or more that confirms none becomes a box door
    in its place."""
    # Corners are pixel centres, box edges half a pixel out from them.
    boxes = np.array([[*d.corners_px.min(axis=0), *d.corners_px.max(axis=0)] for d in doors])
    boxes = boxes.reshape(-1, 4) + 0.5
    kept: list[Door] = []
    taken = np.zeros(len(doors), bool)
    for region in regions:
        overlap = box_iou(region.box_px, boxes) if len(boxes) else np.zeros(0)
        confirmed = np.nonzero((overlap >= confirm_iou) & ~taken)[0]
        if len(confirmed):
            taken[confirmed] = True
            kept.extend(doors[i] for i in confirmed)
        elif region.score >= box_min_score and not (overlap >= confirm_iou).any():
            kept.append(Door(region.corners_px(), region.score, from_edges=False))
    return kept


def _door_shaped(quads_px: np.ndarray, camera_matrix: np.ndarray, cfg: DoorDetectorConfig):
    """Q bools: the world rectangle of each quadrilateral (Q×4×2, input px) has a door's
    aspect, and a phone's eye level crosses it where it crosses a door (where the perspective
    says; see :mod:`cityar_tracker.absolute_pose.door_shape`)."""
    aspect = metric_aspect(quads_px, camera_matrix)
    share, convergence = eye_level_fraction(quads_px)
    ok = (aspect >= cfg.min_metric_aspect) & (aspect <= cfg.max_metric_aspect)
    low, high = cfg.eye_level_share
    placed = convergence >= cfg.eye_level_min_convergence_deg
    return ok & (~placed | ((share >= low) & (share <= high)))


def _stands_on_floor(
    quads_px: np.ndarray, oriented: np.ndarray, cfg: DoorDetectorConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Per quadrilateral (Q×4×2, working px): does a floor line continue its bottom beside it
    (Q bool), and does the image show where it would be (Q bool)?

    Floor lines are the lines through the vanishing point of the door's top and bottom lines
    (the wall's horizontal lines), from the bottom line itself down to
    ``floor_line_below_rel`` of the posts below it. One is there where the edge map fills it
    (``floor_line_min_fill``, edges across the line) over ``floor_line_reach`` of the door's
    width outward from one bottom corner at least; one below ``floor_line_near_rel`` of the
    posts (a plinth or a step, not the recess's threshold) also runs on under the door, as the
    wall's foot does and a neighbouring picture's bottom edge does not. A line is read where
    ``floor_line_min_inside`` of it lies inside the image (border margin excluded); the floor
    line is shown where the bottom line's own continuation is read on one side at least."""
    q = np.asarray(quads_px, np.float64)
    h, w = oriented.shape
    tl, tr, br, bl = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    width = np.linalg.norm(br - bl, axis=1)
    post = 0.5 * (np.linalg.norm(bl - tl, axis=1) + np.linalg.norm(br - tr, axis=1))
    along = (br - bl) / np.maximum(width, 1e-9)[:, None]
    down = np.stack([-along[:, 1], along[:, 0]], axis=1)
    down *= np.where(down[:, 1] < 0, -1.0, 1.0)[:, None]
    ones = np.ones((len(q), 1))
    vanishing = np.cross(
        np.cross(np.hstack([tl, ones]), np.hstack([tr, ones])),
        np.cross(np.hstack([bl, ones]), np.hstack([br, ones])),
    )
    # Offsets below the bottom line: the line itself, one px above it (corner noise) and down
    # to the band's depth in steps of the edge map's dilation (2 r + 1 px wide: no gaps).
    depth = cfg.floor_line_below_rel * post + 1.0
    step = 2 * cfg.fill_tolerance_px
    steps = np.concatenate([[0.0, -1.0], np.arange(step, depth.max(initial=0.0) + step, step)])
    shift = np.minimum(steps[None], depth[:, None])  # Q×K
    t = np.linspace(*cfg.floor_line_reach, cfg.floor_line_samples)
    under = np.linspace(0.1, 0.9, cfg.floor_line_samples)
    v, vz = vanishing[:, :2], vanishing[:, 2]
    segments = []
    # Left of the door, right of it, under it.
    for corner, along_rel in ((bl, -t), (br, t), (bl, under)):
        # The lines through the vanishing point and the corner shifted down by `shift` are a
        # pencil: at `tau` px along the bottom line their offset is shift · (1 + g · tau)
        # (g = 0 where the vanishing point is at infinity), g = −det[V, d, a] / det[V, c, d]
        # with V the vanishing point, c the corner, d = down and a = along as directions.
        det_vda = vz * (down[:, 0] * along[:, 1] - down[:, 1] * along[:, 0])
        rel = corner * vz[:, None] - v
        det_vcd = rel[:, 0] * down[:, 1] - rel[:, 1] * down[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.where(np.abs(det_vcd) > 1e-12, -det_vda / det_vcd, 0.0)
        tau = along_rel[None] * width[:, None]  # Q×S
        stretch = 1.0 + g[:, None] * tau  # Q×S
        base = corner[:, None] + tau[..., None] * along[:, None]  # Q×S×2
        offset = shift[:, :, None] * stretch[:, None]  # Q×K×S
        segments.append(base[:, None] + offset[..., None] * down[:, None, None])  # Q×K×S×2
    pts = np.stack(segments, axis=1)  # Q×3×K×S×2
    m = cfg.border_margin_px
    inside = (
        (pts[..., 0] >= m)
        & (pts[..., 0] <= w - 1 - m)
        & (pts[..., 1] >= m)
        & (pts[..., 1] <= h - 1 - m)
    )
    # Degenerate quadrilaterals (NaN) read outside the image.
    flat = np.nan_to_num(pts.reshape(-1, len(t), 2), nan=-1.0).astype(np.float32)
    codes = np.concatenate(
        [
            cv2.remap(
                oriented,
                flat[k : k + REMAP_MAX_ROWS, :, 0],
                flat[k : k + REMAP_MAX_ROWS, :, 1],
                cv2.INTER_NEAREST,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=0,
            )
            for k in range(0, len(flat), REMAP_MAX_ROWS)
        ]
    ).reshape(inside.shape)
    normal_angle = np.mod(np.arctan2(down[:, 1], down[:, 0]), np.pi)
    bins = np.floor(normal_angle * (ORIENTATION_BINS / np.pi)).astype(np.int64) % ORIENTATION_BINS
    hit = ((codes >> bins[:, None, None, None].astype(np.uint8)) & 1).astype(bool) & inside
    read = inside.mean(axis=3) >= cfg.floor_line_min_inside  # Q×3×K
    filled = read & (hit.sum(axis=3) >= cfg.floor_line_min_fill * np.maximum(inside.sum(axis=3), 1))
    near = shift <= cfg.floor_line_near_rel * post[:, None] + 1.0  # Q×K
    line = (filled[:, 0] | filled[:, 1]) & (near | filled[:, 2])
    return line.any(axis=1), read[:, :2, 0].any(axis=1)


def _canny(blurred: np.ndarray, cfg: DoorDetectorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Canny edges of a grey or BGR image and the direction-aware edge map for the fill ratio
    (``oriented``: H×W uint8, bit b set where an edge pixel within ``fill_tolerance_px`` has its
    gradient direction in bin b or a neighbouring bin; ORIENTATION_BINS = 8 bits)."""
    planes = cv2.split(blurred) if blurred.ndim == 3 else [blurred]
    gxs = [cv2.Sobel(c, cv2.CV_16S, 1, 0, ksize=3) for c in planes]
    gys = [cv2.Sobel(c, cv2.CV_16S, 0, 1, ksize=3) for c in planes]
    mags = [
        cv2.add(cv2.absdiff(x, 0), cv2.absdiff(y, 0), dtype=cv2.CV_16U)
        for x, y in zip(gxs, gys, strict=True)
    ]
    # Colour edges: per pixel the channel with the strongest gradient, so a door as bright as
    # its wall but of another hue still has edges (the first channel wins a tie).
    gx, gy, magnitude = gxs[0], gys[0], mags[0]
    for x, y, m in zip(gxs[1:], gys[1:], mags[1:], strict=True):
        stronger = cv2.compare(m, magnitude, cv2.CMP_GT)
        gx = cv2.copyTo(x, stronger, gx)
        gy = cv2.copyTo(y, stronger, gy)
        magnitude = cv2.max(m, magnitude)
    sample = magnitude[::2, ::2].ravel()
    rank = min(int(cfg.canny_high_percentile / 100.0 * len(sample)), len(sample) - 1)
    high = max(float(np.partition(sample, rank)[rank]), cfg.canny_min_high)
    edges = cv2.Canny(gx, gy, cfg.canny_low_ratio * high, high, L2gradient=False)
    m = cfg.border_margin_px
    if m > 0:
        edges[:m], edges[-m:], edges[:, :m], edges[:, -m:] = 0, 0, 0, 0
    # Gradient direction modulo 180° of the edge pixels, in ORIENTATION_BINS bins, as bits.
    on = edges > 0
    angle = cv2.phase(gx[on].astype(np.float32), gy[on].astype(np.float32)).ravel()
    bins = (np.floor(angle * (ORIENTATION_BINS / np.pi)).astype(np.int32)) % ORIENTATION_BINS
    bit = np.left_shift(1, bins).astype(np.uint8)
    # A bin and its neighbours (circular: 0° and 180° are one direction).
    spread = bit | _rotate_bits(bit, 1) | _rotate_bits(bit, -1)
    code = np.zeros(edges.shape, np.uint8)
    code[on] = spread
    # OR over the (2r+1)² neighbourhood: dilation of a bit mask, shift by shift.
    r = cfg.fill_tolerance_px
    padded = np.pad(code, r)
    h, w = code.shape
    oriented = np.zeros_like(code)
    for dv in range(2 * r + 1):
        for du in range(2 * r + 1):
            oriented |= padded[dv : dv + h, du : du + w]
    return edges, oriented


def _rotate_bits(bits: np.ndarray, k: int) -> np.ndarray:
    """Circular shift of ORIENTATION_BINS-bit codes by ``k`` bits (uint8)."""
    k %= ORIENTATION_BINS
    return ((bits << k) | (bits >> (ORIENTATION_BINS - k))).astype(np.uint8)


def _segments(edges: np.ndarray, cfg: DoorDetectorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Posts (merged near-vertical lines, P×4 as u0 v0 u1 v1 with v0 < v1) and lintel-like
    segments (L×4) from the contours' straight pieces."""
    contours, _ = cv2.findContours(edges, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    approx = [
        cv2.approxPolyDP(c, cfg.polygon_epsilon_px, closed=False)
        for c in contours
        if len(c) >= cfg.min_segment_px
    ]
    if not approx:
        return np.empty((0, 4)), np.empty((0, 4))
    # Consecutive corners of one contour are a piece; the last corner of a contour and the first
    # of the next are not.
    corners = np.concatenate(approx).reshape(-1, 2).astype(np.float64)
    within = np.ones(len(corners) - 1, bool)
    within[np.cumsum([len(a) for a in approx])[:-1] - 1] = False
    seg = np.hstack([corners[:-1][within], corners[1:][within]])
    d = seg[:, 2:] - seg[:, :2]
    length = np.hypot(d[:, 0], d[:, 1])
    keep = length >= cfg.min_segment_px
    seg, d = seg[keep], d[keep]
    tilt_from_vertical = np.degrees(np.arctan2(np.abs(d[:, 0]), np.abs(d[:, 1])))
    vertical = tilt_from_vertical <= cfg.post_max_tilt_deg
    lintel = (90.0 - tilt_from_vertical) <= cfg.lintel_max_tilt_deg
    # Contours trace both sides of a one-pixel edge: drop exact reversed duplicates (endpoints
    # in lexicographic order; pixel coordinates are integers < 2¹⁶, so one int64 key each).
    lintels = seg[lintel & ~vertical]
    swap = (lintels[:, 0] > lintels[:, 2]) | (
        (lintels[:, 0] == lintels[:, 2]) & (lintels[:, 1] > lintels[:, 3])
    )
    lintels[swap] = lintels[swap][:, [2, 3, 0, 1]]
    key = lintels.astype(np.int64) @ np.array([1 << 48, 1 << 32, 1 << 16, 1], np.int64)
    lintels = lintels[np.unique(key, return_index=True)[1]]
    return _merge_posts(seg[vertical], cfg), lintels


def _merge_posts(seg: np.ndarray, cfg: DoorDetectorConfig) -> np.ndarray:
    """Merge near-vertical segments on one line (handles, hinges and clutter break a door's
    posts into pieces); P×4 with the top end first. Longest segment first as the seed; the
    pairwise tests (direction, distance from the seed's line, position along it) are computed
    once for all pairs."""
    if len(seg) == 0:
        return np.empty((0, 4))
    flip = seg[:, 1] > seg[:, 3]
    seg = seg.copy()
    seg[flip] = seg[flip][:, [2, 3, 0, 1]]
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    directions = (seg[:, 2:] - seg[:, :2]) / length[:, None]
    normals = np.stack([-directions[:, 1], directions[:, 0]], axis=1)
    cos_tol = math.cos(math.radians(cfg.merge_angle_deg))
    # [i, j]: segment j seen from seed i's line (start at seg i's top end).
    rel0 = seg[None, :, :2] - seg[:, None, :2]
    rel1 = seg[None, :, 2:] - seg[:, None, :2]
    near_all = np.abs(directions @ directions.T) >= cos_tol
    near_all &= np.abs(np.einsum("ijk,ik->ij", rel0, normals)) <= cfg.merge_distance_px
    near_all &= np.abs(np.einsum("ijk,ik->ij", rel1, normals)) <= cfg.merge_distance_px
    a0 = np.einsum("ijk,ik->ij", rel0, directions)
    a1 = np.einsum("ijk,ik->ij", rel1, directions)
    lo_all, hi_all = np.minimum(a0, a1), np.maximum(a0, a1)
    used = np.zeros(len(seg), bool)
    merged = []
    for i in np.argsort(-length):
        if used[i]:
            continue
        near = near_all[i] & ~used
        near[i] = True
        members = np.flatnonzero(near)
        if len(members) == 1:
            used[i] = True
            merged.append(seg[i])
            continue
        # Chain along the line from the seed only across small gaps: a door post must not
        # swallow a collinear edge far above or below it (a roof line, a floor-tile joint).
        lo, hi = lo_all[i, members], hi_all[i, members]
        start, end = 0.0, float(length[i])
        chained = members == i
        while True:
            span = end - start
            gap = cfg.merge_gap_px + cfg.merge_gap_ratio * span
            # A long piece on the line may lie further off (a handle hides a post's middle).
            gap = np.where(hi - lo >= cfg.bridge_min_ratio * span, cfg.bridge_gap_ratio * span, gap)
            gap = np.maximum(gap, cfg.merge_gap_px + cfg.merge_gap_ratio * span)
            reach = ~chained & (lo <= end + gap) & (hi >= start - gap)
            if not reach.any():
                break
            chained |= reach
            start, end = min(start, float(lo[reach].min())), max(end, float(hi[reach].max()))
        members = members[chained]
        used[members] = True
        p0, direction, normal = seg[i, :2], directions[i], normals[i]
        offsets = np.concatenate(
            [np.einsum("jk,k->j", rel0[i, members], normal), rel1[i, members] @ normal]
        )
        offset = float(np.average(offsets, weights=np.tile(length[members], 2)))
        base = p0 + offset * normal
        merged.append(np.hstack([base + start * direction, base + end * direction]))
    return np.array(merged)


def _line_params(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Parameter s along lines a (broadcast …×2) where they meet lines b: a0 + s (a1 − a0);
    NaN where parallel."""
    da, db = a1 - a0, b1 - b0
    denom = da[..., 0] * db[..., 1] - da[..., 1] * db[..., 0]
    num = (b0[..., 0] - a0[..., 0]) * db[..., 1] - (b0[..., 1] - a0[..., 1]) * db[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.abs(denom) > 1e-9, num / denom, np.nan)


def _fill_ratios(
    p0: np.ndarray, p1: np.ndarray, oriented: np.ndarray, cfg: DoorDetectorConfig
) -> np.ndarray:
    """Thesis eq 4.6 for M sides at once (M×2 endpoints): overlapping length / total length on
    the edge map, counting only edge pixels whose gradient lies across the side (±1 bin), so
    texture and clutter running along a side do not fill it."""
    if len(p0) == 0:
        return np.empty(0)
    d = p1 - p0
    normal_angle = np.mod(np.arctan2(d[:, 0], -d[:, 1]), np.pi)
    bins = np.floor(normal_angle * (ORIENTATION_BINS / np.pi)).astype(np.int64) % ORIENTATION_BINS
    t = np.linspace(0.0, 1.0, cfg.fill_samples, dtype=np.float32)
    p0f, df = p0.astype(np.float32), d.astype(np.float32)
    map_u = p0f[:, None, 0] + t[None] * df[:, None, 0]
    map_v = p0f[:, None, 1] + t[None] * df[:, None, 1]
    # Nearest-pixel reads; outside the image reads 0 (no edge). remap maps have < 2¹⁵ rows.
    codes = np.concatenate(
        [
            cv2.remap(
                oriented,
                map_u[k : k + REMAP_MAX_ROWS],
                map_v[k : k + REMAP_MAX_ROWS],
                cv2.INTER_NEAREST,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=0,
            )
            for k in range(0, len(map_u), REMAP_MAX_ROWS)
        ]
    )
    hit = (codes >> bins[:, None].astype(np.uint8)) & 1
    return hit.mean(axis=1)


def _door_candidates(
    posts: np.ndarray,
    lintels: np.ndarray,
    oriented: np.ndarray,
    shape: tuple[int, int],
    cfg: DoorDetectorConfig,
) -> list[tuple[np.ndarray, float]]:
    """Groups of four corners: two posts closed by a top and a bottom line (a lintel-like
    segment crossing the posts near their ends, or the line joining the ends), vectorised over
    all post pairs."""
    h, w = shape
    diagonal = math.hypot(w, h)
    if len(posts) < 2:
        return []
    length = np.hypot(posts[:, 2] - posts[:, 0], posts[:, 3] - posts[:, 1])
    posts = posts[length >= 0.6 * cfg.min_post_rel * diagonal]
    length = length[length >= 0.6 * cfg.min_post_rel * diagonal]
    if len(posts) < 2:
        return []
    mid_u = 0.5 * (posts[:, 0] + posts[:, 2])
    angle = np.degrees(np.arctan2(posts[:, 2] - posts[:, 0], posts[:, 3] - posts[:, 1]))
    i, j = np.nonzero(mid_u[None, :] - mid_u[:, None] > cfg.min_width_rel * diagonal)
    gap = mid_u[j] - mid_u[i]
    ok = gap <= cfg.max_width_rel * diagonal
    ok &= np.abs(angle[i] - angle[j]) <= cfg.posts_max_angle_diff_deg
    shorter = np.minimum(length[i], length[j])
    ok &= shorter >= cfg.min_post_length_ratio * np.maximum(length[i], length[j])
    overlap = np.minimum(posts[i, 3], posts[j, 3]) - np.maximum(posts[i, 1], posts[j, 1])
    ok &= overlap >= 0.7 * shorter
    i, j = i[ok], j[ok]
    if len(i) == 0:
        return []
    la0, la1 = posts[i, :2], posts[i, 2:]
    ra0, ra1 = posts[j, :2], posts[j, 2:]
    ends = {}
    for end, window in (("top", (-0.15, 0.3)), ("bottom", (0.7, 1.15))):
        # Options: the join of the posts' ends (index 0) and every lintel crossing both posts
        # within the window of their length.
        a = la0 if end == "top" else la1
        b = ra0 if end == "top" else ra1
        # The join of the posts' ends, each end also slid along its post (a post's end is
        # uncertain by a pixel or two, and a line that misses the edge by that fills nothing).
        ua = (la1 - la0) / np.linalg.norm(la1 - la0, axis=1, keepdims=True)
        ub = (ra1 - ra0) / np.linalg.norm(ra1 - ra0, axis=1, keepdims=True)
        slides = np.array(JOIN_SLIDES_PX)
        sa_, sb_ = np.meshgrid(slides, slides, indexing="ij")
        sa_, sb_ = sa_.ravel(), sb_.ravel()
        join_pair = np.repeat(np.arange(len(i)), len(sa_))
        join_a = a[join_pair] + np.tile(sa_, len(i))[:, None] * ua[join_pair]
        join_b = b[join_pair] + np.tile(sb_, len(i))[:, None] * ub[join_pair]
        option_pair, ca_all, cb_all = join_pair, join_a, join_b
        if len(lintels):
            l0, l1 = lintels[None, :, :2], lintels[None, :, 2:]
            sa = _line_params(la0[:, None], la1[:, None], l0, l1)
            sb = _line_params(ra0[:, None], ra1[:, None], l0, l1)
            good = (sa >= window[0]) & (sa <= window[1]) & (sb >= window[0]) & (sb <= window[1])
            # The lintel segment must span a fair part of the gap between the posts.
            ca = la0[:, None] + sa[..., None] * (la1 - la0)[:, None]
            cb = ra0[:, None] + sb[..., None] * (ra1 - ra0)[:, None]
            seg_len = np.hypot(*(lintels[:, 2:] - lintels[:, :2]).T)[None]
            span = np.hypot(*(cb - ca).transpose(2, 0, 1))
            good &= seg_len >= 0.2 * span
            q, k = np.nonzero(good)
            option_pair = np.concatenate([join_pair, q])
            ca_all = np.vstack([join_a, ca[q, k]])
            cb_all = np.vstack([join_b, cb[q, k]])
        fill = _fill_ratios(ca_all, cb_all, oriented, cfg)
        # An end line is judged with the posts it cuts: the posts must run on edges up to it
        # (a floor-tile line below a door crosses the posts' extensions, which are not edges).
        # Only options whose line fills enough can make a door: the posts are judged for those.
        usable = np.flatnonzero(fill >= (cfg.min_top_fill if end == "top" else cfg.min_bottom_fill))
        far_a = (la1 if end == "top" else la0)[option_pair[usable]]
        far_b = (ra1 if end == "top" else ra0)[option_pair[usable]]
        rank_score = np.full(len(fill), -np.inf)
        rank_score[usable] = fill[usable] + 0.5 * (
            _fill_ratios(ca_all[usable], far_a, oriented, cfg)
            + _fill_ratios(cb_all[usable], far_b, oriented, cfg)
        )
        # The best and the second-best option per pair (a frame's top above its leaf's top both
        # fill well, and which is the model's opening is decided later).
        order = np.lexsort((-rank_score, option_pair))
        group_start = np.searchsorted(option_pair[order], np.arange(len(i)))
        counts = np.bincount(option_pair, minlength=len(i))
        first = order[group_start]
        second = order[np.minimum(group_start + 1, group_start + counts - 1)]
        ends[end] = (first, second, fill, ca_all, cb_all)
    top_first, top_second, top_fills, top_a, top_b = ends["top"]
    bottom_first, bottom_second, bottom_fills, bottom_a, bottom_b = ends["bottom"]
    combos = [(top_first, bottom_first), (top_second, bottom_first), (top_first, bottom_second)]
    t_idx = np.concatenate([c[0] for c in combos])
    b_idx = np.concatenate([c[1] for c in combos])
    top_fill, tl, tr = top_fills[t_idx], top_a[t_idx], top_b[t_idx]
    bottom_fill, bl, br = bottom_fills[b_idx], bottom_a[b_idx], bottom_b[b_idx]
    ok = (top_fill >= cfg.min_top_fill) & (bottom_fill >= cfg.min_bottom_fill)
    # The second-best options duplicate the best where a pair has only one.
    pair_of = np.tile(np.arange(len(i)), len(combos))
    _, unique = np.unique(np.stack([pair_of, t_idx, b_idx], axis=1), axis=0, return_index=True)
    keep_unique = np.zeros(len(ok), bool)
    keep_unique[unique] = True
    ok &= keep_unique
    if not ok.any():
        return []
    tl, tr, bl, br = tl[ok], tr[ok], bl[ok], br[ok]
    top_fill, bottom_fill = top_fill[ok], bottom_fill[ok]
    left_fill = _fill_ratios(tl, bl, oriented, cfg)
    right_fill = _fill_ratios(tr, br, oriented, cfg)
    out = []
    for n in np.flatnonzero(np.minimum(left_fill, right_fill) >= cfg.min_post_fill):
        corners = np.array([tl[n], tr[n], br[n], bl[n]])
        fills = (left_fill[n], right_fill[n], top_fill[n], bottom_fill[n])
        score = _score(corners, fills, cfg, diagonal)
        if score >= cfg.min_score:
            out.append((corners, score))
    return out


def _score(
    corners: np.ndarray,
    fills: tuple[float, float, float, float],
    cfg: DoorDetectorConfig,
    diagonal: float,
) -> float:
    """Fill ratios weighted by how reliably each side is visible, gated by the size and shape
    tests (eq 4.4, 4.5); 0 when a test fails."""
    tl, tr, br, bl = corners
    left_len = float(np.linalg.norm(bl - tl))
    right_len = float(np.linalg.norm(br - tr))
    top_len = float(np.linalg.norm(tr - tl))
    bottom_len = float(np.linalg.norm(br - bl))
    post_rel = max(left_len, right_len) / diagonal
    width_rel = max(top_len, bottom_len) / diagonal
    if not cfg.min_post_rel <= post_rel <= cfg.max_post_rel:
        return 0.0
    if not cfg.min_width_rel <= width_rel <= cfg.max_width_rel:
        return 0.0
    aspect = 0.5 * (left_len + right_len) / max(0.5 * (top_len + bottom_len), 1e-9)
    if not cfg.min_aspect <= aspect <= cfg.max_aspect:
        return 0.0
    for a, b in ((tl, tr), (bl, br)):
        tilt = math.degrees(math.atan2(abs(b[1] - a[1]), abs(b[0] - a[0])))
        if tilt > cfg.lintel_max_tilt_deg:
            return 0.0
    quad = corners.astype(np.float32)
    if cv2.contourArea(quad) <= 0 or not cv2.isContourConvex(quad):
        return 0.0
    left_fill, right_fill, top_fill, bottom_fill = fills
    return float(0.32 * left_fill + 0.32 * right_fill + 0.24 * top_fill + 0.12 * bottom_fill)


def _suppress(
    candidates: list[tuple[np.ndarray, float]], cfg: DoorDetectorConfig
) -> list[tuple[np.ndarray, float, list[np.ndarray]]]:
    """Keep the best of overlapping candidates (a door's leaf, frame and their halves overlap);
    distinct quadrilaterals that nearly coincide with a kept one (IoU ≥ 0.6: frame vs leaf)
    become its alternatives."""
    kept: list[tuple[np.ndarray, float, list[np.ndarray]]] = []
    for corners, score in sorted(candidates, key=lambda c: -c[1]):
        overlaps = [(_iou(corners, k), n) for n, (k, _, _) in enumerate(kept)]
        hit = [(iou, n) for iou, n in overlaps if iou > cfg.overlap_iou]
        if not hit:
            if len(kept) < cfg.max_doors:
                kept.append((corners, score, []))
            continue
        iou, n = max(hit)
        k, _, alts = kept[n]
        distinct = all(np.abs(corners - other).max() > 1.5 for other in (k, *alts))
        if iou >= 0.6 and distinct and len(alts) < cfg.max_alternatives:
            alts.append(corners)
    return kept


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    inter, _ = cv2.intersectConvexConvex(a.astype(np.float32), b.astype(np.float32))
    union = cv2.contourArea(a.astype(np.float32)) + cv2.contourArea(b.astype(np.float32)) - inter
    return float(inter / union) if union > 0 else 0.0
