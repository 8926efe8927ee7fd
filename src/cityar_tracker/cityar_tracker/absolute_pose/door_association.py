"""Which model door is the door in the image — without the user touching it (thesis 4.3.2 let
the user tap the door; here the system decides).

Every detection × candidate model door gives a PnP pose (IPPE, branch by gravity). A hypothesis
is kept when the camera it implies stands on the door's viewing side, in front of it, and near
the coarse position; among those, the lowest cost wins: the reprojection error of the four
corners, the distance to the coarse position, the disagreement with gravity and with the coarse
heading (each over its σ), less the support of the door's model neighbourhood in the image
(projected model edges landing on image edges). An explicit door id restricts the candidates to
that door.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from cityar_tracker.absolute_pose.door_detector import Door
from cityar_tracker.absolute_pose.pnp import PnPSolution, gravity_error_rad, solve_pnp
from cityar_tracker.absolute_pose.recessed_opening import OpeningObservation
from cityar_tracker.errors import TrackerError


@dataclass(frozen=True)
class CandidateDoor:
    """A model door: gml:id and its corners (4×3, map, m; TL, TR, BR, BL seen from the side
    ``normal_map`` points to).

    ``space_map_xy`` (a shapely geometry, map xy, m), when given, is the plan of the space the
    door belongs to (its room's box, else its building's footprint: a box would hold the yard of
    an L-shaped building), and ``camera_in_space`` says on which side of it a camera seeing this
    face stands: inside for the face turned to the room, outside for the other. A door is seen
    mirrored from its far side, so this free-space test is what tells the two faces apart when
    no coarse position or absolute heading is known. ``reveal_m`` is how far the door
    sits back in its wall on this side; ``edges_map_m`` (S×2×3, map, m) the model segments a
    camera on this side sees around the door (for support and edge refinement)."""

    door_id: str
    corners_map_m: np.ndarray
    normal_map: np.ndarray
    space_map_xy: BaseGeometry | None = None
    camera_in_space: bool = True
    reveal_m: float = 0.0
    edges_map_m: np.ndarray | None = None

    @property
    def aspect(self) -> float:
        """Height / width of the door (its posts' and its top and bottom's mean lengths)."""
        c = np.asarray(self.corners_map_m, np.float64)
        sides = np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)  # top, right, bottom, left
        return float((sides[1] + sides[3]) / max(sides[0] + sides[2], 1e-9))

    def in_space(self, position_map_m: np.ndarray) -> bool:
        """Is the position (map, m; its xy) within ``SPACE_MARGIN_M`` of the door's space?
        True when the door has none."""
        if self._space_grown is None:
            return True
        return bool(shapely.contains_xy(self._space_grown, *np.asarray(position_map_m)[:2]))

    @cached_property
    def _space_grown(self) -> BaseGeometry | None:
        if self.space_map_xy is None:
            return None
        grown = self.space_map_xy.buffer(SPACE_MARGIN_M)
        shapely.prepare(grown)
        return grown

    def observed_as(self, corners_px: np.ndarray) -> OpeningObservation:
        """This face of the door matched to an image quadrilateral (4×2 px)."""
        return OpeningObservation(self.corners_map_m, self.normal_map, self.reveal_m, corners_px)


@dataclass(frozen=True)
class CoarsePose:
    """What the sensors say before the image: gravity's down in camera_optical (unit), the
    coarse camera position in map (m) with its σ, and the coarse camera-to-map rotation (its
    heading from the magnetometer) with its heading σ (rad). Any part may be None."""

    gravity_down_cam: np.ndarray | None = None
    gravity_sigma_rad: float = math.radians(2.0)
    position_map_m: np.ndarray | None = None
    position_sigma_m: float = 3.0
    r_map_from_cam: np.ndarray | None = None
    heading_sigma_rad: float = math.radians(20.0)


@dataclass(frozen=True)
class Association:
    """The chosen detection (and which of its quadrilaterals: ``corners_px``) and model door,
    how the quadrilateral reads on the door (``opening``: which sides are the wall hole's), its
    PnP pose, the cost terms (σ-normalised) and the other readings of the quadrilateral that
    fit its corners as well (``ties``: pose and reading each), which the corners cannot tell
    from the chosen one."""

    detection_index: int
    corners_px: np.ndarray
    door: CandidateDoor
    opening: OpeningObservation
    solution: PnPSolution
    cost: float
    terms: dict[str, float]
    ties: tuple[tuple[PnPSolution, OpeningObservation], ...] = ()


# Cost weight of full neighbourhood support (support is in [0, 1]).
SUPPORT_WEIGHT = 4.0
# Cost of using a detection's lower-scored quadrilateral instead of its best one.
ALTERNATIVE_PENALTY = 3.0
# A hypothesis whose camera is this many σ from the coarse position is not considered.
POSITION_GATE_SIGMA = 4.0
# Nor one whose reprojection RMS exceeds this (px): the quad cannot be that door.
MAX_RMS_PX = 8.0
# Nor one tilted against gravity by more than this many σ: a false quad (a poster, a window
# frame) seen as the door implies a camera on its side; a hand-held phone's pose agrees with the
# accelerometer's down within a few degrees.
GRAVITY_GATE_SIGMA = 5.0
# Nor one whose camera is not at a hand-held height above the door's sill (m): the door stands on
# the floor the user walks on.
HAND_HEIGHT_ABOVE_SILL_M = (0.5, 2.5)
# Nor one whose heading is this many σ off the orientation filter's: with the magnetometer's
# heading (σ ≈ 25–35° indoors) this still rejects a door seen mirrored, from its other face.
HEADING_GATE_SIGMA = 3.0
# Levenberg–Marquardt steps per visibility round when a hypothesis is re-solved past a reveal:
# 8 left a 20 cm reveal seen at 45° at 2 px RMS, 30 reach its 0.1 px (the chosen one is refined
# further).
REVEAL_LM_STEPS = 30
# Readings whose corners' χ² is within this of the best one's are told apart by nothing.
READING_TIE_CHI2 = 1.0
# A jamb narrower than this in the image (px) cannot be told from the door's edge beside it:
# its side is not re-read as the hole's.
MIN_JAMB_PX = 1.0
# Casing widths (m) a flush door's quadrilateral is read with first (a gap of 1-2 cm around the
# leaf, architraves and frames up to 15 cm; between them the χ²'s vertex), and the χ² drop of
# the corners that takes a casing reading over the plain one.
CASING_WIDTHS_M = (0.05, 0.10, 0.15)
CASING_VERTEX_STEPS = 3
# A vertex this close (m) to a width tried ends the search: a millimetre is 0.1° at 5 m.
CASING_TOLERANCE_M = 2e-4
CASING_MIN_GAIN = 4.0
# Slack of the free-space box test (m): a camera in a doorway is in both spaces.
SPACE_MARGIN_M = 0.3


def heading_of(r_map_from_cam: np.ndarray) -> float:
    """Azimuth of the camera's optical axis in map (rad, from +x East counter-clockwise)."""
    forward = r_map_from_cam[:, 2]
    return math.atan2(float(forward[1]), float(forward[0]))


def associate(
    detections: Sequence[Door],
    doors: Sequence[CandidateDoor],
    k: np.ndarray,
    dist: np.ndarray | None,
    coarse: CoarsePose,
    door_id: str | None = None,
    support: Callable[[CandidateDoor, np.ndarray], float] | None = None,
    pixel_sigma_px: float = 1.0,
) -> Association:
    """The best (detection, door) pair under ``coarse``; ``support(door, t_cam_from_map)`` in
    [0, 1] scores the door's neighbourhood in the image. Raises TrackerError when nothing fits
    (the message says why)."""
    if not detections:
        raise TrackerError("no door detected in the image")
    pool = [d for d in doors if door_id is None or d.door_id == door_id]
    if not pool:
        raise TrackerError(
            f"door {door_id!r} is not among the candidate doors"
            if door_id
            else "no candidate model doors (is the selection empty?)"
        )
    plausible: list[Association] = []
    rejected: dict[str, int] = {}
    # A learned box is where a door is, not its corners: no PnP target.
    hypotheses = [
        (index, quad, rank)
        for index, detection in enumerate(detections)
        if detection.from_edges
        for rank, quad in enumerate((detection.corners_px, *detection.alternatives))
    ]
    if not hypotheses:
        raise TrackerError(
            f"no door outlined by the image's edges ({len(detections)} found by the learned "
            "stage only, whose boxes are no pose)"
        )
    for index, quad, rank in hypotheses:
        for door in pool:
            try:
                solution = solve_pnp(
                    door.corners_map_m,
                    quad,
                    k,
                    dist,
                    method="ippe",
                    gravity_down_cam=coarse.gravity_down_cam,
                    gravity_sigma_rad=coarse.gravity_sigma_rad,
                    refine=False,
                    pixel_sigma_px=pixel_sigma_px,
                    with_covariance=False,
                )
            except TrackerError:
                rejected["no pose"] = rejected.get("no pose", 0) + 1
                continue
            # Gate on the corner pose first with the gates a reading of the corners (reveal,
            # casing) cannot move by metres: only a plausible hypothesis pays for the readings.
            _, reason = _terms(solution, door, coarse, pixel_sigma_px, shape_gates=False)
            opening = door.observed_as(quad)
            if not reason:
                solution, opening, ties = _best_reading(
                    solution, opening, k, dist, coarse, pixel_sigma_px
                )
                terms, reason = _terms(solution, door, coarse, pixel_sigma_px)
            if reason:
                rejected[reason] = rejected.get(reason, 0) + 1
                continue
            if rank:
                terms["alternative"] = ALTERNATIVE_PENALTY
            plausible.append(Association(index, quad, door, opening, solution, 0.0, terms, ties))
    if not plausible:
        why = ", ".join(f"{n}× {r}" for r, n in sorted(rejected.items()))
        raise TrackerError(f"no detection fits a candidate door ({why})")
    # The neighbourhood's support only ranks hypotheses: one alone needs none (it is the
    # association's dearest term, an edge search per hypothesis).
    if support is not None and len(plausible) > 1:
        for a in plausible:
            a.terms["support"] = -SUPPORT_WEIGHT * support(a.door, a.solution.t_cam_from_map)
    return min(
        (replace(a, cost=float(sum(a.terms.values()))) for a in plausible), key=lambda a: a.cost
    )


def _best_reading(
    solution: PnPSolution,
    opening: OpeningObservation,
    k: np.ndarray,
    dist: np.ndarray | None,
    coarse: CoarsePose,
    pixel_sigma_px: float,
) -> tuple[PnPSolution, OpeningObservation, tuple[tuple[PnPSolution, OpeningObservation], ...]]:
    """The reading of the quadrilateral on the door whose corners fit best, with its pose, and
    the other readings that fit as well (χ² within ``READING_TIE_CHI2``) with theirs.

    A recessed door: the corner pose re-solved with the sides it shows from where it puts the
    camera, and re-read with the sides whose jamb shows ``MIN_JAMB_PX`` or more taken as the
    hole's edge instead of the door's. A flush door: read as outlined by a casing of each of
    ``CASING_WIDTHS_M``, kept only when that lowers the corners' χ² by ``CASING_MIN_GAIN``
    (one more parameter fits any noise a little better)."""

    def solved(reading: OpeningObservation, start: np.ndarray) -> PnPSolution:
        t_cam_from_map, _ = reading.solve(
            start,
            k,
            dist,
            pixel_sigma_px,
            coarse.gravity_down_cam,
            coarse.gravity_sigma_rad,
            iterations=REVEAL_LM_STEPS,
        )
        g_err = (
            float("nan")
            if coarse.gravity_down_cam is None
            else gravity_error_rad(t_cam_from_map, coarse.gravity_down_cam)
        )
        return replace(
            solution,
            t_cam_from_map=t_cam_from_map,
            rms_px=reading.rms_px(t_cam_from_map, k, dist),
            gravity_error_rad=g_err,
        )

    if opening.reveal_m <= 0.0:
        cased = _best_casing(opening, solution, solved)
        gain = _corners_chi2(solution.rms_px, pixel_sigma_px) - _corners_chi2(
            cased[0].rms_px, pixel_sigma_px
        )
        return (*cased, ()) if gain >= CASING_MIN_GAIN else (solution, opening, ())
    if opening.occluded_sides(solution.t_map_from_cam[:3, 3]).any():
        solution = solved(opening, solution.t_cam_from_map)
    jambs = np.flatnonzero(
        opening.jambs_in_view_px(solution.t_cam_from_map, k, dist) >= MIN_JAMB_PX
    )
    fits = [(solution, opening)] + [
        (solved(reading, solution.t_cam_from_map), reading)
        for reading in opening.readings(jambs)[1:]
    ]
    best = min(fits, key=lambda f: f[0].rms_px)
    # The readings the corners cannot tell from the best (from in front, with every jamb in
    # view, the hole's outline is the door's moved by the reveal: an exact fit either way).
    best_chi2 = _corners_chi2(best[0].rms_px, pixel_sigma_px)
    ties = tuple(
        fit
        for fit in fits
        if fit is not best
        and _corners_chi2(fit[0].rms_px, pixel_sigma_px) - best_chi2 < READING_TIE_CHI2
    )
    return best[0], best[1], ties


def _corners_chi2(rms_px: float, pixel_sigma_px: float) -> float:
    """χ² of a quadrilateral's four corners (two residuals each) at the corners' σ, from their
    RMS distance (px)."""
    return 4.0 * rms_px**2 / pixel_sigma_px**2


def _best_casing(
    opening: OpeningObservation,
    plain: PnPSolution,
    solved: Callable[[OpeningObservation, np.ndarray], PnPSolution],
) -> tuple[PnPSolution, OpeningObservation]:
    """The casing width (``CASING_WIDTHS_M`` and up to ``CASING_VERTEX_STEPS`` vertices of the
    corners' χ², which is near quadratic in it) whose reading fits the corners best, with its
    pose; each width solved from the nearest one's pose."""
    widths = [0.0]
    fits = [(plain, opening)]
    for width in CASING_WIDTHS_M:
        reading = replace(opening, casing_m=width)
        widths.append(width)
        fits.append((solved(reading, fits[-1][0].t_cam_from_map), reading))
    for _ in range(CASING_VERTEX_STEPS):
        order = np.argsort(widths)
        w = np.asarray(widths)[order]
        e = np.array([fits[k][0].rms_px ** 2 for k in order])
        best = int(np.argmin(e))
        first = min(max(best - 1, 0), len(w) - 3)
        a, b, _ = np.polyfit(w[first : first + 3], e[first : first + 3], 2)
        if a <= 0.0:
            break
        vertex = float(np.clip(-b / (2 * a), 0.0, CASING_WIDTHS_M[-1]))
        if min(abs(vertex - x) for x in widths) < CASING_TOLERANCE_M:
            break
        reading = replace(opening, casing_m=vertex)
        widths.append(vertex)
        fits.append((solved(reading, fits[order[best]][0].t_cam_from_map), reading))
    return min(fits, key=lambda f: f[0].rms_px)


def _terms(
    solution: PnPSolution,
    door: CandidateDoor,
    coarse: CoarsePose,
    pixel_sigma_px: float,
    shape_gates: bool = True,
) -> tuple[dict[str, float], str | None]:
    """The cost terms of a hypothesis, or why it is none. ``shape_gates`` False leaves out the
    gates a reading of the corners moves by more than centimetres and a degree (their fit, the
    camera's height and tilt: a casing read as the door's edge tilts a frontal pose far)."""
    t_map_from_cam = solution.t_map_from_cam
    position = t_map_from_cam[:3, 3]
    centre = door.corners_map_m.mean(axis=0)
    if float((position - centre) @ door.normal_map) <= 0.0:
        return {}, "camera behind the door"
    if shape_gates and solution.rms_px > MAX_RMS_PX:
        return {}, "corners do not fit the door's shape"
    if door.space_map_xy is not None and door.in_space(position) != door.camera_in_space:
        return {}, "camera not in the free space this face of the door is seen from"
    height = float(position[2] - door.corners_map_m[:, 2].min())
    if shape_gates and not HAND_HEIGHT_ABOVE_SILL_M[0] <= height <= HAND_HEIGHT_ABOVE_SILL_M[1]:
        return {}, "camera not at a hand-held height above the door's sill"
    terms = {"reprojection": (solution.rms_px / pixel_sigma_px) ** 2}
    if coarse.gravity_down_cam is not None:
        g = gravity_error_rad(solution.t_cam_from_map, coarse.gravity_down_cam)
        if shape_gates and g > GRAVITY_GATE_SIGMA * coarse.gravity_sigma_rad:
            return {}, "pose disagrees with gravity"
        terms["gravity"] = (g / coarse.gravity_sigma_rad) ** 2
    if coarse.position_map_m is not None:
        offset = float(np.linalg.norm(position - np.asarray(coarse.position_map_m)))
        if offset > POSITION_GATE_SIGMA * coarse.position_sigma_m:
            return {}, "far from the coarse position"
        terms["position"] = (offset / coarse.position_sigma_m) ** 2
    if coarse.r_map_from_cam is not None:
        delta = heading_of(t_map_from_cam[:3, :3]) - heading_of(coarse.r_map_from_cam)
        delta = math.atan2(math.sin(delta), math.cos(delta))
        if abs(delta) > HEADING_GATE_SIGMA * coarse.heading_sigma_rad:
            return {}, "pose disagrees with the heading"
        terms["heading"] = (delta / coarse.heading_sigma_rad) ** 2
    return terms, None
