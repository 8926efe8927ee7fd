"""What an image shows of a door that sits back in its wall (a reveal), and the pose problem
that follows from it.

A model door is usually set back from the wall face it is seen from (in the LOD4 sample by half
the wall, 10 cm). Seen from beyond one of its edges, the wall's near jamb hides a strip of the
door: on that side the quadrilateral a detector finds is bounded by the edge of the hole in the
wall face, not by the door's edge — at 3 m and 40° that is 8 cm, ~14 px at 640×480. Taking that
corner as the door's corner tilts the PnP pose by degrees. So each side of the door is either
its own edge (the jamb on that side faces the camera) or the wall hole's edge in front of it
(the jamb turns away and occludes), decided from the camera position; a corner between two
visible door edges is a point correspondence, any other corner is held by its two sides as
point-to-line distances (the image corner is where the two projected lines meet).

Where a jamb faces the camera the image shows two edges on that side, the door's and, a strip
further out, the hole's; a detector may outline either (the hole's is often the stronger: wall
against jamb). ``on_hole`` says which sides of the quadrilateral are the hole's although their
jamb is in view; the association tries the readings and keeps the one the corners fit best.
Likewise a door in a flush wall often has a casing (a frame a few centimetres wide around its
posts and top, standing on the floor beside it) whose outer edge is the one outlined:
``casing_m`` reads the quadrilateral as the door grown by that much.

Sides are numbered from the corners TL TR BR BL: 0 top (TL→TR), 1 right, 2 bottom, 3 left.
Frames: map (m), camera_optical, pixels of an undistorted image; poses ``t_cam_from_map``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import cv2
import numpy as np

from cityar_ros.rigid_transform import invert_rigid
from cityar_tracker.absolute_pose.pnp import Extra, PoseProblem, dist_coeffs, stacked_residuals

# Rounds of "decide the visible sides, solve": one flip at most in practice.
MAX_VISIBILITY_ROUNDS = 3


@dataclass(frozen=True)
class OpeningObservation:
    """A model opening (corners 4×3 map m, TL TR BR BL seen from ``normal_map``'s side; the
    reveal depth ``reveal_m``, 0 when flush) and the image quadrilateral matched to it
    (``corners_px`` 4×2, same order)."""

    corners_map_m: np.ndarray
    normal_map: np.ndarray
    reveal_m: float
    corners_px: np.ndarray
    on_hole: tuple[bool, bool, bool, bool] = (False, False, False, False)
    casing_m: float = 0.0

    @cached_property
    def outline_corners_map_m(self) -> np.ndarray:
        """The corners (4×3, map m) of what the quadrilateral outlines in the door's plane: the
        door's, grown by ``casing_m`` on its posts and top."""
        corners = np.asarray(self.corners_map_m, np.float64)
        if self.casing_m <= 0.0:
            return corners
        right = corners[1] - corners[0]
        up = corners[0] - corners[3]
        right, up = right / np.linalg.norm(right), up / np.linalg.norm(up)
        grow = np.array([-right + up, right + up, right, -right])
        return corners + self.casing_m * grow

    def hole_sides(self, camera_map_m: np.ndarray) -> np.ndarray:
        """Per side (4 bool): is the quadrilateral's side the wall hole's edge (hidden door
        edge, or read so by ``on_hole``)?"""
        if self.reveal_m <= 0.0:
            return np.zeros(4, bool)
        return self.occluded_sides(camera_map_m) | np.asarray(self.on_hole, bool)

    def readings(self, sides: np.ndarray) -> list[OpeningObservation]:
        """This observation read with each subset of ``sides`` (indices) taken as the hole's
        edge; the first is the plain reading (none)."""
        out = []
        for mask in range(1 << len(sides)):
            on_hole = np.zeros(4, bool)
            on_hole[[s for b, s in enumerate(sides) if mask >> b & 1]] = True
            out.append(replace(self, on_hole=tuple(bool(v) for v in on_hole)))
        return out

    def jambs_in_view_px(
        self, t_cam_from_map: np.ndarray, k: np.ndarray, dist: np.ndarray | None
    ) -> np.ndarray:
        """Per side (4, px): how wide the jamb shows in the image, between the door's edge and
        the hole's (at the sides' midpoints); 0 where it is hidden or the door is flush."""
        if self.reveal_m <= 0.0:
            return np.zeros(4)
        corners = np.asarray(self.corners_map_m, np.float64)
        mid = 0.5 * (corners + np.roll(corners, -1, axis=0))
        ends = np.concatenate([mid, mid + self.reveal_m * np.asarray(self.normal_map)])
        rvec = cv2.Rodrigues(t_cam_from_map[:3, :3])[0]
        uv, _ = cv2.projectPoints(ends, rvec, t_cam_from_map[:3, 3], k, dist_coeffs(dist))
        uv = uv.reshape(2, 4, 2)
        width = np.linalg.norm(uv[1] - uv[0], axis=1)
        width[self.occluded_sides(invert_rigid(t_cam_from_map)[:3, 3])] = 0.0
        return width

    def occluded_sides(self, camera_map_m: np.ndarray) -> np.ndarray:
        """Per side (4 bool): is the door's edge hidden by the wall in front of it? It is when
        the camera stands outside the plane of that side's jamb."""
        if self.reveal_m <= 0.0:
            return np.zeros(4, bool)
        corners, inward = self._jambs
        return np.einsum("sk,sk->s", np.asarray(camera_map_m) - corners, inward) < 0.0

    @cached_property
    def _jambs(self) -> tuple[np.ndarray, np.ndarray]:
        """A point on each side (its start corner, 4×3) and the side jamb's normal pointing into
        the opening (4×3, in the door's plane, across the side)."""
        corners = np.asarray(self.corners_map_m, np.float64)
        normal = np.asarray(self.normal_map, np.float64)
        along = np.roll(corners, -1, axis=0) - corners
        along /= np.linalg.norm(along, axis=1, keepdims=True)
        inward = corners.mean(axis=0) - 0.5 * (corners + np.roll(corners, -1, axis=0))
        inward -= np.sum(inward * along, axis=1, keepdims=True) * along
        inward -= np.outer(inward @ normal, normal)
        return corners, inward

    def visible_outline_map_m(self, camera_map_m: np.ndarray) -> np.ndarray:
        """The four sides (4×2×3, map m) that bound what the camera sees of the opening."""
        corners = self.outline_corners_map_m
        front = self.reveal_m * np.asarray(self.normal_map, np.float64)
        sides = np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)
        sides[self.hole_sides(camera_map_m)] += front
        return sides

    def problem(
        self,
        t_cam_from_map: np.ndarray,
        k: np.ndarray,
        dist: np.ndarray | None,
        pixel_sigma_px: float,
        gravity_down_cam: np.ndarray | None = None,
        gravity_sigma_rad: float = np.radians(1.0),
        extra: Extra | None = None,
    ) -> PoseProblem:
        """The least-squares problem of this observation with the sides visible from the
        camera of ``t_cam_from_map``; ``extra`` adds residuals (e.g. edge samples)."""
        camera = invert_rigid(t_cam_from_map)[:3, 3]
        hidden = self.hole_sides(camera)
        corners_px = np.asarray(self.corners_px, np.float64)
        corners_map_m = self.outline_corners_map_m
        if hidden.all():
            # The whole hole outlined: its corners are points, in the wall's face.
            corners_map_m = corners_map_m + self.reveal_m * np.asarray(self.normal_map)
            hidden = np.zeros(4, bool)
        as_point = ~(hidden | np.roll(hidden, 1))  # corner i lies between sides i−1 and i
        blocks = [] if extra is None else [extra]
        if not as_point.all():
            outline = self.visible_outline_map_m(camera)
            lines, targets = [], []
            for i in np.flatnonzero(~as_point):
                for side in ((i - 1) % 4, i):
                    lines.append(outline[side])
                    targets.append(corners_px[i])
            blocks.append(
                _line_residuals(np.array(lines), np.array(targets), k, dist, pixel_sigma_px)
            )
        return PoseProblem(
            corners_map_m[as_point],
            corners_px[as_point],
            k,
            dist,
            pixel_sigma_px,
            gravity_down_cam,
            gravity_sigma_rad,
            extra=stacked_residuals(blocks),
        )

    def solve(
        self,
        t_cam_from_map: np.ndarray,
        k: np.ndarray,
        dist: np.ndarray | None,
        pixel_sigma_px: float,
        gravity_down_cam: np.ndarray | None = None,
        gravity_sigma_rad: float = np.radians(1.0),
        extra: Extra | None = None,
        iterations: int = 30,
    ) -> tuple[np.ndarray, PoseProblem]:
        """Levenberg–Marquardt (at most ``iterations`` steps per round) from ``t_cam_from_map``,
        re-deciding the visible sides until they no longer change; the pose and the problem it
        solved."""
        current = t_cam_from_map
        for _ in range(MAX_VISIBILITY_ROUNDS):
            before = self.hole_sides(invert_rigid(current)[:3, 3])
            problem = self.problem(
                current, k, dist, pixel_sigma_px, gravity_down_cam, gravity_sigma_rad, extra
            )
            current, _ = problem.solve(current, iterations)
            if np.array_equal(before, self.hole_sides(invert_rigid(current)[:3, 3])):
                break
        return current, problem

    def edges_seen_with(self, segments_map_m: np.ndarray, camera_map_m: np.ndarray) -> np.ndarray:
        """``segments_map_m`` (S×2×3) with every segment lying on one of the opening's sides or
        the wall hole's sides replaced by the four sides the camera sees (first in the result):
        a hidden door edge has no image edge to refine against."""
        corners = np.asarray(self.corners_map_m, np.float64)
        front = self.reveal_m * np.asarray(self.normal_map, np.float64)
        sides = np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)
        known = np.concatenate([sides, sides + front]) if self.reveal_m > 0 else sides
        segments = np.asarray(segments_map_m, np.float64).reshape(-1, 2, 3)
        keep = ~np.any(
            _on_segment(segments[:, 0], known) & _on_segment(segments[:, 1], known), axis=1
        )
        return np.concatenate([self.visible_outline_map_m(camera_map_m), segments[keep]])

    def rms_px(self, t_cam_from_map: np.ndarray, k: np.ndarray, dist: np.ndarray | None) -> float:
        """RMS (px) of the corner residuals (point or line distances) at a pose."""
        residuals = self.problem(t_cam_from_map, k, dist, 1.0).residuals(t_cam_from_map)
        return float(np.sqrt(np.mean(residuals**2) * 2.0)) if len(residuals) else 0.0


def _line_residuals(
    lines_map_m: np.ndarray,
    targets_px: np.ndarray,
    k: np.ndarray,
    dist: np.ndarray | None,
    sigma_px: float,
) -> Extra:
    """Signed distances (/σ) of image points to projected 3D lines (L×2×3 ↔ L×2), with their
    Jacobian: for a line through p1, p2 and a point whose foot is at p1 + t (p2 − p1), the
    distance moves by −n·((1 − t) dp1 + t dp2), n the line's unit normal."""
    ends = np.ascontiguousarray(lines_map_m.reshape(-1, 3))
    d = dist_coeffs(dist)

    def extra(rvec: np.ndarray, tvec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # Plain arithmetic on the few lines: einsum and norm cost more than the projection.
        projected, jac = cv2.projectPoints(ends, rvec, tvec, k, d)
        p0, p1 = projected[0::2, 0], projected[1::2, 0]  # L×2: the lines' ends in the image
        j = jac[:, :6]
        j0u, j0v, j1u, j1v = j[0::4], j[1::4], j[2::4], j[3::4]  # L×6 each: end, u or v
        ux, uy = p1[:, 0] - p0[:, 0], p1[:, 1] - p0[:, 1]
        length_sq = np.maximum(ux * ux + uy * uy, 1e-18)
        length = np.sqrt(length_sq)
        nx, ny = uy / length, -ux / length
        wx, wy = targets_px[:, 0] - p0[:, 0], targets_px[:, 1] - p0[:, 1]
        t = ((wx * ux + wy * uy) / length_sq)[:, None]
        distance = wx * nx + wy * ny
        nx, ny = nx[:, None], ny[:, None]
        j_distance = -((1.0 - t) * (nx * j0u + ny * j0v) + t * (nx * j1u + ny * j1v))
        return distance / sigma_px, j_distance / sigma_px

    return extra


def _on_segment(points: np.ndarray, segments: np.ndarray, tolerance_m: float = 0.01) -> np.ndarray:
    """(P×K bool): point p lies within ``tolerance_m`` of segment k (P×3, K×2×3)."""
    a, b = segments[:, 0], segments[:, 1]
    ab = b - a
    t = np.einsum("pkj,kj->pk", points[:, None] - a[None], ab) / np.sum(ab * ab, axis=1)
    foot = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return np.linalg.norm(points[:, None] - foot, axis=2) < tolerance_m
