"""The absolute camera pose from one image (thesis 4.3.2, extended): detect doors, associate a
detection with a model door using gravity and the coarse pose, PnP, optionally refine against the
model edges around the door, and report the pose of camera_optical in map with a covariance.

Pure core: numpy/OpenCV; the node shell (absolute_pose_node) feeds it messages and the store.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from cityar_ros.camera_model import CameraModel
from cityar_ros.rigid_transform import invert_rigid
from cityar_tracker.absolute_pose.door_association import (
    Association,
    CandidateDoor,
    CoarsePose,
    associate,
)
from cityar_tracker.absolute_pose.door_detector import Door, DoorDetector
from cityar_tracker.absolute_pose.edge_refinement import (
    edge_matches,
    edge_support,
    edges_chi2,
    refine_with_edges,
)
from cityar_tracker.absolute_pose.facade_visibility import distinct_segments
from cityar_tracker.absolute_pose.recessed_opening import OpeningObservation
from cityar_tracker.errors import TrackerError

# How far inside the image (px) a door's corners must lie to be its corners.
IMAGE_BORDER_PX = 2.0
# A reading of the door's outline whose model edges around lie worse on the image than the
# chosen one's by this much χ² (edge_refinement.edges_chi2) is no rival: the likelihood-ratio
# test's 95 % point for one parameter, as for the casing's width (door_association).
EDGE_TIE_MARGIN = 4.0
# The model's edges within this much (m) of a door's corner beyond its reveal — its outline, the
# wall hole's and the jambs' — are the door's own: its reading places them, the surroundings not.
DOOR_OWN_EDGE_M = 0.05
# A fix whose model neighbourhood (the other openings, the room's lines, the facades in sight:
# not the door's own outline, which any pose from its corners fits) puts at least
# MIN_NEIGHBOURHOOD_SAMPLES edge samples in the image must lay them on image edges: at least
# MIN_NEIGHBOURHOOD_SHARE of them find an edge within 3 px, or, on a facade that shows its
# openings faintly, more than chance does — by MIN_NEIGHBOURHOOD_GAIN of them over the samples
# moved NEIGHBOURHOOD_CHANCE_PX to either side along their normals (what the texture alone
# gives). Measured: a door read 66° off its pose (a trapezoid of misplaced corners that fits
# them at 0.65 px) laid 0.14 of its neighbourhood on edges, as much as the brick texture beside;
# right fixes 0.27 at their 1st percentile on five development recordings, but the share alone
# cost 27 of 185 right fixes on held-out models with faint facades; chance alone refuses a right
# pose whose floor line lies in a textured floor (21 of 56 on, 24 beside). With the facades in
# sight every fix outside has 116 or more samples: a window read as the door (1.7 m / 12° off)
# lays 80 of 615 on edges, 83 beside.
MIN_NEIGHBOURHOOD_SAMPLES = 20
MIN_NEIGHBOURHOOD_SHARE = 0.25
MIN_NEIGHBOURHOOD_GAIN = 0.1
NEIGHBOURHOOD_CHANCE_PX = 6.0


@dataclass(frozen=True)
class AbsolutePoseConfig:
    """``corner_sigma_px``: the detector's corner accuracy assumed in the PnP weights;
    ``outline_sigma_m`` (m): how far the outline a detector finds may lie from the model door's
    edge (the leaf, the gap around it or the frame: 1–2 cm apart), counted in the fix's
    covariance of a flush door's fix — at 40° off the door's normal a width 2 % off turns the
    pose by 1.4°;
    ``refine_edges``: refine with the model edges when given; ``use_support``: score the model
    neighbourhood of each hypothesis in the association.

    ``max_position_sigma_m`` (m) and ``max_rotation_sigma_deg`` (°): a pose whose own
    covariance is wider than this (the root of its position / rotation trace) is not a fix.
    Half the accuracy a published fix must have (0.3 m, 2°, issue #21), so that a fix meets it
    at two of its σ: far from a small door the planar PnP's yaw is ambiguous by several
    degrees, and such a fix, taken, was off by 0.6–2.9 m / 5–19° (16 of 80 wrong fixes kept at
    twice these limits, 3 at them, over two models × three simulator seeds; `make bench`'s
    bench_absolute_pose_models). 0 turns a limit off.
    """

    corner_sigma_px: float = 0.7
    outline_sigma_m: float = 0.015
    refine_edges: bool = True
    use_support: bool = True
    max_position_sigma_m: float = 0.15
    max_rotation_sigma_deg: float = 1.0


@dataclass
class AbsolutePose:
    """Result of one estimate. On success ``t_map_from_cam`` (4×4, camera_optical → map) and
    ``covariance`` (6×6: x y z m, rx ry rz rad about map axes); ``door_id`` and the detection
    index it came from with the quadrilateral used (``door_corners_px``, 4×2 px: the
    detection's or one of its alternatives); ``n_points`` the correspondences that carried the pose (4 corners plus
    edge samples). ``message`` says what happened either way."""

    success: bool
    message: str
    detections: list[Door] = field(default_factory=list)
    detect_ms: float = 0.0
    t_map_from_cam: np.ndarray | None = None
    covariance: np.ndarray | None = None
    door_id: str = ""
    detection_index: int = -1
    door_corners_px: np.ndarray | None = None
    reprojection_error_px: float = float("nan")
    n_points: int = 0
    latency_ms: float = 0.0


def _distort(points_px: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Undistorted pixels (same K) → pixels of the distorted input image."""
    if not camera.distorted:
        return points_px
    k = camera.k
    normalised = (np.asarray(points_px, np.float64) - k[:2, 2]) / np.diag(k)[:2]
    rays = np.hstack([normalised, np.ones((len(normalised), 1))])
    uv, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), k, camera.dist_coeffs)
    return uv.reshape(-1, 2)


def within_image(door: Door, shape: tuple[int, ...]) -> Door | None:
    """The door with only its quadrilaterals whose corners all lie ``IMAGE_BORDER_PX`` or more
    inside the image (None when none does): a corner on the border is where the image ends,
    not the door's corner, and taken as one it tilts the pose by degrees."""
    height, width = shape[:2]
    lo, hi = IMAGE_BORDER_PX, np.array([width, height]) - 1 - IMAGE_BORDER_PX

    def inside(quad: np.ndarray) -> bool:
        return bool(np.all((quad >= lo) & (quad <= hi)))

    quads = [q for q in (door.corners_px, *door.alternatives) if inside(q)]
    if not quads:
        return None
    return Door(quads[0], door.score, tuple(quads[1:]), door.from_edges)


class AbsolutePoseEstimator:
    """Holds the detector and the configuration; ``estimate`` is the whole pipeline."""

    def __init__(
        self, detector: DoorDetector | None = None, config: AbsolutePoseConfig | None = None
    ) -> None:
        self.detector = detector or DoorDetector()
        self.config = config or AbsolutePoseConfig()
        self._maps: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def undistort(self, image: np.ndarray, camera: CameraModel) -> tuple[np.ndarray, CameraModel]:
        """The image without lens distortion (same K) and its camera; maps cached per camera."""
        if not camera.distorted:
            return image, camera
        h, w = image.shape[:2]
        key = camera.k.tobytes() + camera.dist_coeffs.tobytes() + bytes([h % 256, w % 256])
        if key not in self._maps:
            self._maps[key] = cv2.initUndistortRectifyMap(
                camera.k, camera.dist_coeffs, None, camera.k, (w, h), cv2.CV_16SC2
            )
        map1, map2 = self._maps[key]
        undistorted = cv2.remap(image, map1, map2, cv2.INTER_LINEAR)
        return undistorted, camera.undistorted()

    def estimate(
        self,
        image: np.ndarray,
        camera: CameraModel,
        doors: list[CandidateDoor],
        coarse: CoarsePose | None = None,
        door_id: str | None = None,
        edges_at: Callable[[np.ndarray], np.ndarray | None] | None = None,
    ) -> AbsolutePose:
        """Pose from ``image`` (BGR or grey uint8, distorted as ``camera`` says).

        ``doors`` are the candidate model doors (the store's selection), ``coarse`` the sensor
        prior, ``door_id`` an explicit door (a tap); each door's ``edges_map_m`` (its visible
        model neighbourhood) serves the association's support and the edge refinement.
        ``edges_at`` gives the model edges a camera at a map position (m) sees around it (the
        facades in sight, or its room's lines: ``DoorCandidates.tracking_edges``): they join the
        edge refinement and the neighbourhood a fix must lay on the image — the building's
        corners, roof line and the openings of the other walls pin the yaw a door's outline
        leaves loose and expose a window read as the door.
        """
        start = time.perf_counter()
        coarse = coarse or CoarsePose()
        # Lens distortion bends a door's straight edges: detect, fit and refine on the
        # undistorted image (same K, no distortion); report detections in input pixels.
        distorted_camera = camera
        image, camera = self.undistort(image, camera)
        # The candidates' own shapes widen the detector's (a double door is squatter than a
        # single door's 1.5–4 height / width).
        aspects = [d.aspect for d in doors if door_id is None or d.door_id == door_id]
        detection = self.detector.detect(
            image,
            camera_matrix=camera.k,
            door_aspects=(min(aspects), max(aspects)) if aspects else None,
        )
        reported = [
            Door(
                _distort(d.corners_px, distorted_camera),
                d.score,
                tuple(_distort(a, distorted_camera) for a in d.alternatives),
                d.from_edges,
            )
            for d in detection.doors
        ]
        result = AbsolutePose(False, "", reported, detection.ms)
        cfg = self.config

        # The edge searches read one float image (grey: a third of the colour's sampling).
        image_f = (cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image).astype(
            np.float32
        )

        def support(door: CandidateDoor, t_cam_from_map: np.ndarray) -> float:
            segments = door.edges_map_m
            if segments is None or len(segments) == 0:
                return 0.0
            return edge_support(image_f, segments, t_cam_from_map, camera.k, camera.dist_coeffs)

        def refused(message: str, rms_px: float = float("nan")) -> AbsolutePose:
            result.message = message
            result.reprojection_error_px = rms_px
            result.latency_ms = (time.perf_counter() - start) * 1000.0
            return result

        whole = [kept for d in detection.doors if (kept := within_image(d, image.shape))]
        if detection.doors and not whole:
            return refused(
                f"{len(detection.doors)} door(s) found, each cut by the image's border: no "
                "corners to take a pose from"
            )
        try:
            chosen: Association = associate(
                whole,
                doors,
                camera.k,
                camera.dist_coeffs,
                coarse,
                door_id=door_id,
                support=support if cfg.use_support else None,
                pixel_sigma_px=cfg.corner_sigma_px,
            )
        except TrackerError as err:
            return refused(str(err))
        corners_px = chosen.corners_px
        opening = chosen.opening
        # The association's pose is its best IPPE branch (already past a reveal).
        t_cam_from_map = chosen.solution.t_cam_from_map
        n_points = 4
        segments = chosen.door.edges_map_m
        message = f"door {chosen.door.door_id} from detection {chosen.detection_index}"
        edges = cfg.refine_edges and segments is not None and len(segments) > 0

        def surroundings(own: np.ndarray, camera_map_m: np.ndarray) -> np.ndarray:
            """``own`` (S×2×3) with the edges in sight from the camera, less the door's."""
            extra = edges_at(camera_map_m) if edges_at is not None else None
            if extra is None or not len(extra):
                return own
            # A room's lines come both with a door seen from inside it and as the room's.
            return distinct_segments(np.concatenate([own, _away_from_door(extra, chosen.door)]))

        def refine(
            t_start: np.ndarray, reading: OpeningObservation
        ) -> tuple[np.ndarray, int, np.ndarray]:
            """The pose refined on the door's edges as ``reading`` has them and the model
            edges around, the edge samples that carried it, and the edges used."""
            camera_map_m = invert_rigid(t_start)[:3, 3]
            seen = surroundings(reading.edges_seen_with(segments, camera_map_m), camera_map_m)
            refined = refine_with_edges(
                image_f,
                camera.k,
                camera.dist_coeffs,
                t_start,
                reading,
                seen,
                coarse.gravity_down_cam,
                coarse.gravity_sigma_rad,
                corner_sigma_px=cfg.corner_sigma_px,
            )
            if not refined.n_edge_points:
                return t_start, 0, seen
            return refined.t_cam_from_map, refined.n_edge_points, seen

        if edges:
            t_cam_from_map, n_edge, seen_segments = refine(t_cam_from_map, opening)
            if n_edge:
                n_points += n_edge
                message += f", refined with {n_edge} edge samples"
        corner_terms = (
            camera.k,
            camera.dist_coeffs,
            cfg.corner_sigma_px,
            coarse.gravity_down_cam,
            coarse.gravity_sigma_rad,
        )
        if n_points == 4:
            t_cam_from_map, _ = opening.solve(t_cam_from_map, *corner_terms)
        # The covariance counts the outline's own ambiguity (leaf, gap or frame: metres, so
        # more pixels near than far) beside the detector's pixel noise — around a flush door,
        # where nothing modelled bounds it; a recessed door's outline lies on the hole's or the
        # door's edge, and the readings decide which (or say they cannot, below). Measured: the
        # same σ on recessed doors too (a third of it, even) leaves the shipped LOD4 room's
        # 60 s look-around without a single fix.
        door_in_cam = t_cam_from_map[:3, :3] @ chosen.door.corners_map_m.mean(axis=0)
        depth_m = max(float(door_in_cam[2] + t_cam_from_map[2, 3]), 0.1)
        outline_m = cfg.outline_sigma_m if chosen.door.reveal_m <= 0.0 else 0.0
        outline_px = float(camera.k[0, 0]) * outline_m / depth_m
        problem = opening.problem(
            t_cam_from_map,
            camera.k,
            camera.dist_coeffs,
            float(np.hypot(cfg.corner_sigma_px, outline_px)),
            coarse.gravity_down_cam,
            coarse.gravity_sigma_rad,
        )
        covariance = problem.covariance(t_cam_from_map)
        if n_points > 4:
            # The edge samples tighten the pose; their share of information is not in the
            # corner-only covariance, so scale it by the point count (conservatively, √).
            covariance = covariance * np.sqrt(4.0 / n_points)
        rms = opening.rms_px(t_cam_from_map, camera.k, camera.dist_coeffs)
        sigma_position_m = float(np.sqrt(max(np.trace(covariance[:3, :3]), 0.0)))
        sigma_rotation_deg = float(np.degrees(np.sqrt(max(np.trace(covariance[3:, 3:]), 0.0))))
        # Readings as good as the chosen one further apart than a fix may be off (the contract:
        # twice the σ limits) leave the pose undecided — unless the model's edges around the
        # door, each reading refined on them, tell them apart.
        rivals = []

        def too_far(apart: tuple[float, float]) -> bool:
            return (cfg.max_position_sigma_m > 0 and apart[0] > 2 * cfg.max_position_sigma_m) or (
                cfg.max_rotation_sigma_deg > 0 and apart[1] > 2 * cfg.max_rotation_sigma_deg
            )

        for tie_solution, tie_reading in chosen.ties:
            t_tie = tie_solution.t_cam_from_map
            # A reading already as near as a fix may be off needs no refinement to be no rival
            # (refined on the same edges it only comes nearer); refining the others is the
            # estimate's dearest step.
            if not too_far(_apart(t_tie, t_cam_from_map)):
                continue
            if edges:
                t_tie, _, _ = refine(t_tie, tie_reading)
            apart = _apart(t_tie, t_cam_from_map)
            if too_far(apart):
                rivals.append((t_tie, *apart))
        if rivals and edges and n_points > 4:
            chi2 = edges_chi2(
                image_f,
                seen_segments,
                [t_cam_from_map, *(r[0] for r in rivals)],
                camera.k,
                camera.dist_coeffs,
            )
            # The chosen reading stands where its edges beat every rival's by the margin; a
            # rival that beats it so would be the reading, but one reading winning on the edges
            # while losing on the corners is too little to publish.
            rivals = [
                r for r, c in zip(rivals, chi2[1:], strict=True) if c - chi2[0] < EDGE_TIE_MARGIN
            ]
        if rivals:
            rival_m = max(r[1] for r in rivals)
            rival_deg = max(r[2] for r in rivals)
            return refused(
                f"{message}: not a fix, the door's outline reads two ways as well, "
                f"{rival_m:.2f} m / {rival_deg:.1f}° apart",
                rms,
            )
        if segments is not None and len(segments):
            around = surroundings(
                _without_outline(segments, chosen.door.corners_map_m),
                invert_rigid(t_cam_from_map)[:3, 3],
            )
            visible, (on, *beside) = edge_matches(
                image_f,
                around,
                t_cam_from_map,
                camera.k,
                camera.dist_coeffs,
                offsets_px=(0.0, -NEIGHBOURHOOD_CHANCE_PX, NEIGHBOURHOOD_CHANCE_PX),
            )
            chance = max(beside)
            if (
                visible >= MIN_NEIGHBOURHOOD_SAMPLES
                and on < MIN_NEIGHBOURHOOD_SHARE * visible
                and on - chance < MIN_NEIGHBOURHOOD_GAIN * visible
            ):
                return refused(
                    f"{message}: not a fix, the model around the door does not lie on the "
                    f"image ({on} of {visible} edge samples found an edge, {chance} beside "
                    "them)",
                    rms,
                )
        if (cfg.max_position_sigma_m > 0 and sigma_position_m > cfg.max_position_sigma_m) or (
            cfg.max_rotation_sigma_deg > 0 and sigma_rotation_deg > cfg.max_rotation_sigma_deg
        ):
            return refused(
                f"{message}: not a fix, too uncertain (σ {sigma_position_m:.2f} m, "
                f"{sigma_rotation_deg:.1f}°; limits {cfg.max_position_sigma_m} m, "
                f"{cfg.max_rotation_sigma_deg}°)",
                rms,
            )
        result.success = True
        result.message = message
        result.t_map_from_cam = invert_rigid(t_cam_from_map)
        result.covariance = covariance
        result.door_id = chosen.door.door_id
        result.detection_index = chosen.detection_index
        result.door_corners_px = _distort(corners_px, distorted_camera)
        result.reprojection_error_px = rms
        result.n_points = n_points
        result.latency_ms = (time.perf_counter() - start) * 1000.0
        return result


def _apart(t_a_cam_from_map: np.ndarray, t_b_cam_from_map: np.ndarray) -> tuple[float, float]:
    """How far apart two camera poses put the camera: position (m) and rotation (°)."""
    a, b = invert_rigid(t_a_cam_from_map), invert_rigid(t_b_cam_from_map)
    turn = Rotation.from_matrix(a[:3, :3] @ b[:3, :3].T).magnitude()
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), float(np.degrees(turn))


def _without_outline(segments_map_m: np.ndarray, corners_map_m: np.ndarray) -> np.ndarray:
    """The segments (S×2×3, map) that are not a side of the door's own outline (both ends on
    its corners, to the millimetre)."""
    ends = segments_map_m.reshape(-1, 1, 3)
    on_corner = np.any(np.linalg.norm(ends - corners_map_m[None], axis=2) < 1e-3, axis=1)
    return segments_map_m[~on_corner.reshape(-1, 2).all(axis=1)]


def _away_from_door(segments_map_m: np.ndarray, door: CandidateDoor) -> np.ndarray:
    """The segments (S×2×3, map) not both of whose ends lie within the door's reveal (plus
    ``DOOR_OWN_EDGE_M``) of one of its corners."""
    ends = segments_map_m.reshape(-1, 1, 3)
    reach_m = door.reveal_m + DOOR_OWN_EDGE_M
    near = np.any(np.linalg.norm(ends - door.corners_map_m[None], axis=2) < reach_m, axis=1)
    return segments_map_m[~near.reshape(-1, 2).all(axis=1)]
