"""Refine a door pose against image edges of the model around it (thesis 6.4's future work;
the 1D normal search of its Fig 3.29).

From the pose the door gave, the visible model edges (door frame, wall/floor/ceiling lines,
windows: segments in map) are sampled every few centimetres and projected; at each sample the
image is searched along the projected edge's normal for the strongest step; the pose is then
re-solved with those point-to-line distances added to the door corners (and the gravity prior),
a few times with a shrinking search range. So more than four points carry the pose.

Frames: segments in ``map`` (m), image pixels (u right, v down), poses ``t_cam_from_map``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cityar_tracker.absolute_pose.pnp import dist_coeffs
from cityar_tracker.absolute_pose.recessed_opening import OpeningObservation

SAMPLE_SPACING_M = 0.1
MIN_MATCHES = 12
# (search radius px, Levenberg–Marquardt steps) per round: a few steps per radius, the next,
# narrower search re-solves from there anyway.
STAGES = ((8.0, 5), (3.0, 5), (1.5, 5))


@dataclass(frozen=True)
class EdgeRefinement:
    """The refined pose, how many edge samples carried it, their RMS normal distance (px) and
    the weighted cost before and after."""

    t_cam_from_map: np.ndarray
    n_edge_points: int
    edge_rms_px: float
    cost_before: float
    cost_after: float


def sample_segments(
    segments_map_m: np.ndarray, spacing_m: float = SAMPLE_SPACING_M
) -> tuple[np.ndarray, np.ndarray]:
    """Points along segments (S×2×3, map, m) every ``spacing_m`` (ends excluded) and the unit
    direction of their segment: (P×3, P×3)."""
    segments = np.asarray(segments_map_m, np.float64).reshape(-1, 2, 3)
    delta = segments[:, 1] - segments[:, 0]
    length = np.linalg.norm(delta, axis=1)
    keep = length >= 2 * spacing_m
    segments, delta, length = segments[keep], delta[keep], length[keep]
    counts = (length / spacing_m).astype(int)
    if not counts.sum():
        return np.empty((0, 3)), np.empty((0, 3))
    owner = np.repeat(np.arange(len(counts)), counts)
    # Index of each sample within its segment, then its fraction (k + ½) / n along it.
    k = np.arange(len(owner)) - np.repeat(np.cumsum(counts) - counts, counts)
    t = (k + 0.5) / counts[owner]
    points = segments[owner, 0] + t[:, None] * delta[owner]
    return points, (delta / length[:, None])[owner]


def _project(
    points_map_m: np.ndarray, t_cam_from_map: np.ndarray, k: np.ndarray, dist: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of the points and their depth (m) in camera_optical."""
    cam = points_map_m @ t_cam_from_map[:3, :3].T + t_cam_from_map[:3, 3]
    if not np.any(dist):
        # Pinhole by hand: cv2.projectPoints always computes its Jacobian from Python, which
        # costs seven times the projection of a thousand samples.
        homogeneous = cam @ np.asarray(k, np.float64).T
        with np.errstate(divide="ignore", invalid="ignore"):
            return homogeneous[:, :2] / homogeneous[:, 2:3], cam[:, 2]
    rvec = cv2.Rodrigues(t_cam_from_map[:3, :3])[0]
    uv, _ = cv2.projectPoints(points_map_m, rvec, t_cam_from_map[:3, 3], k, dist)
    return uv.reshape(-1, 2), cam[:, 2]


def visible_samples(
    points: np.ndarray,
    directions: np.ndarray,
    t_cam_from_map: np.ndarray,
    k: np.ndarray,
    dist: np.ndarray,
    shape: tuple[int, int],
    margin_px: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Samples in front of the camera and inside the image: 3D points, pixels, image normals."""
    uv, depth = _project(points, t_cam_from_map, k, dist)
    uv2, _ = _project(points + 0.01 * directions, t_cam_from_map, k, dist)
    h, w = shape
    along = uv2 - uv
    norm = np.linalg.norm(along, axis=1)
    ok = (depth > 0.1) & (norm > 1e-6)
    ok &= (uv[:, 0] >= margin_px) & (uv[:, 0] < w - margin_px)
    ok &= (uv[:, 1] >= margin_px) & (uv[:, 1] < h - margin_px)
    along = along[ok] / norm[ok, None]
    normals = np.stack([-along[:, 1], along[:, 0]], axis=1)
    return points[ok], uv[ok], normals, depth[ok]


def normal_search(
    image_f: np.ndarray,
    uv: np.ndarray,
    normals: np.ndarray,
    radius_px: float,
    min_step: float = 8.0,
) -> tuple[np.ndarray, np.ndarray]:
    """For each pixel position and unit normal, the signed offset (px) along the normal of the
    nearest step of intensity/colour of at least ``min_step`` within ±radius (a local maximum of
    the derivative magnitude, parabolic sub-pixel peak), and its strength (0 where none).
    The nearest rather than the strongest: from a good initial pose the true edge is the near
    one, and a stronger parallel edge (a skirting board above the floor line) must not attract."""
    r = max(2, int(np.ceil(radius_px)))
    offsets = np.arange(-r, r + 1, dtype=np.float64)
    sample = uv[:, None, :] + offsets[None, :, None] * normals[:, None, :]
    profile = cv2.remap(
        image_f,
        sample[..., 0].astype(np.float32),
        sample[..., 1].astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    ).astype(np.float64)
    if profile.ndim == 2:
        profile = profile[..., None]
    derivative = 0.5 * (profile[:, 2:] - profile[:, :-2])
    response = np.sqrt(np.sum(derivative**2, axis=2))
    # Derivative index i sits at offset offsets[i + 1].
    centre = offsets[1:-1]
    local_max = np.zeros_like(response, bool)
    local_max[:, 1:-1] = (
        (response[:, 1:-1] >= response[:, :-2])
        & (response[:, 1:-1] > response[:, 2:])
        & (response[:, 1:-1] >= min_step)
    )
    distance = np.where(local_max, np.abs(centre)[None, :], np.inf)
    peak = np.argmin(distance, axis=1)
    found = np.isfinite(distance[np.arange(len(uv)), peak])
    rows = np.arange(len(uv))
    inner = np.clip(peak, 1, response.shape[1] - 2)
    y0, y1, y2 = response[rows, inner - 1], response[rows, inner], response[rows, inner + 1]
    denom = y0 - 2 * y1 + y2
    delta = np.where(np.abs(denom) > 1e-9, 0.5 * (y0 - y2) / np.where(denom == 0, 1, denom), 0)
    offset = centre[inner] + np.clip(delta, -0.5, 0.5)
    strength = np.where(found, response[rows, inner], 0.0)
    return offset, strength


def edge_distance_residuals(
    points_map_m: np.ndarray,
    normals_px: np.ndarray,
    target_px: np.ndarray,
    k: np.ndarray,
    dist: np.ndarray,
    edge_sigma_px: float,
):
    """A residual block for ``PoseProblem``: each point's projection's distance (px / σ) from
    its found edge pixel along the image normal, with its Jacobian in (rvec, tvec)."""
    normal_u, normal_v = normals_px[:, 0], normals_px[:, 1]
    offset_px = normal_u * target_px[:, 0] + normal_v * target_px[:, 1]

    def edge_residuals(rvec: np.ndarray, tvec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        projected, jac = cv2.projectPoints(points_map_m, rvec, tvec, k, dist)
        scaled = (normal_u * projected[:, 0, 0] + normal_v * projected[:, 0, 1] - offset_px) / (
            edge_sigma_px
        )
        # Huber-like: beyond 2σ the residual grows with the square root, so a wrong match
        # (an edge of furniture beside the wall line) pulls less.
        weight = np.sqrt(np.minimum(1.0, 2.0 / np.maximum(np.abs(scaled), 1e-12)))
        # d distance / d x: the normal-projected rows of the projection Jacobian.
        j_distance = normal_u[:, None] * jac[0::2, :6] + normal_v[:, None] * jac[1::2, :6]
        return scaled * weight, j_distance * (weight / edge_sigma_px)[:, None]

    return edge_residuals


def edge_support(
    image: np.ndarray,
    segments_map_m: np.ndarray,
    t_cam_from_map: np.ndarray,
    k: np.ndarray,
    dist: np.ndarray | None,
    radius_px: float = 3.0,
    min_step: float = 8.0,
) -> float:
    """Share of the visible model-edge samples that find an image step within ``radius_px``
    (0 when none is visible): how well the pose's neighbourhood matches the image."""
    visible, (matched,) = edge_matches(
        image, segments_map_m, t_cam_from_map, k, dist, radius_px, min_step
    )
    return matched / visible if visible else 0.0


def edge_matches(
    image: np.ndarray,
    segments_map_m: np.ndarray,
    t_cam_from_map: np.ndarray,
    k: np.ndarray,
    dist: np.ndarray | None,
    radius_px: float = 3.0,
    min_step: float = 8.0,
    offsets_px: tuple[float, ...] = (0.0,),
) -> tuple[int, list[int]]:
    """How many model-edge samples the pose puts in the image, and for each of ``offsets_px``
    how many of them find an image step within ``radius_px`` of their place moved that far
    along their normal (0: where the pose puts them; a few px: what texture alone finds)."""
    points, directions = sample_segments(segments_map_m)
    if len(points) == 0:
        return 0, [0] * len(offsets_px)
    margin = radius_px + 2 + max(abs(o) for o in offsets_px)
    _, uv, normals, _ = visible_samples(
        points, directions, t_cam_from_map, k, dist_coeffs(dist), image.shape[:2], margin
    )
    if len(uv) == 0:
        return 0, [0] * len(offsets_px)
    image_f = np.asarray(image, np.float32)
    matched = []
    for offset in offsets_px:
        _, strength = normal_search(image_f, uv + offset * normals, normals, radius_px, min_step)
        matched.append(int(np.sum(strength >= min_step)))
    return len(uv), matched


def edges_chi2(
    image: np.ndarray,
    segments_map_m: np.ndarray,
    poses_cam_from_map: list[np.ndarray],
    k: np.ndarray,
    dist: np.ndarray | None,
    radius_px: float = 3.0,
    min_step: float = 8.0,
    edge_sigma_px: float = 1.0,
    correlated_samples: float = 5.0,
) -> np.ndarray:
    """How well each pose (``t_cam_from_map``) lays the model edges on the image, comparably:
    over the samples every pose sees, the normal distance to the nearest image step within
    ``radius_px`` (``radius_px`` where none is), squared in ``edge_sigma_px`` and summed, one
    independent measurement per ``correlated_samples`` neighbouring samples along a line (they
    share its blur and texture). One χ² per pose; differences between them are
    log-likelihood ratios (×2) of the poses."""
    points, directions = sample_segments(segments_map_m)
    d = dist_coeffs(dist)
    h, w = image.shape[:2]
    margin = radius_px + 2
    seen = np.ones(len(points), bool)
    for t in poses_cam_from_map:
        uv, depth = _project(points, t, k, d)
        seen &= (depth > 0.1) & np.all(np.isfinite(uv), axis=1)
        seen &= (uv[:, 0] >= margin) & (uv[:, 0] < w - margin)
        seen &= (uv[:, 1] >= margin) & (uv[:, 1] < h - margin)
    out = np.zeros(len(poses_cam_from_map))
    if not seen.any():
        return out
    image_f = np.asarray(image, np.float32)
    for i, t in enumerate(poses_cam_from_map):
        _, uv, normals, _ = visible_samples(
            points[seen], directions[seen], t, k, d, image.shape[:2], 0.0
        )
        offset, strength = normal_search(image_f, uv, normals, radius_px, min_step)
        distance = np.where(strength >= min_step, np.minimum(np.abs(offset), radius_px), radius_px)
        out[i] = float(np.sum((distance / edge_sigma_px) ** 2)) / correlated_samples
    return out


def refine_with_edges(
    image: np.ndarray,
    k: np.ndarray,
    dist: np.ndarray | None,
    t_cam_from_map: np.ndarray,
    opening: OpeningObservation,
    segments_map_m: np.ndarray,
    gravity_down_cam: np.ndarray | None = None,
    gravity_sigma_rad: float = np.radians(1.0),
    corner_sigma_px: float = 0.5,
    edge_sigma_px: float = 1.0,
    stages: tuple[tuple[float, int], ...] = STAGES,
    min_step: float = 8.0,
) -> EdgeRefinement:
    """Refine ``t_cam_from_map`` with the door's corners as ``opening`` observes them and the
    model edges (S×2×3); the result keeps the input pose when too few edge samples match."""
    d = dist_coeffs(dist)
    image_f = np.asarray(image, np.float32)
    points, directions = sample_segments(segments_map_m)
    base = opening.problem(
        t_cam_from_map, k, d, corner_sigma_px, gravity_down_cam, gravity_sigma_rad
    )
    cost_before = base.cost(t_cam_from_map)
    current = t_cam_from_map
    n_used, rms = 0, float("nan")
    for radius, steps in stages:
        if len(points) == 0:
            break
        p3, uv, normals, _ = visible_samples(
            points, directions, current, k, d, image.shape[:2], radius + 2
        )
        if len(p3) < MIN_MATCHES:
            break
        offset, strength = normal_search(image_f, uv, normals, radius, min_step)
        good = strength >= min_step
        if good.sum() < MIN_MATCHES:
            break
        target = uv[good] + offset[good, None] * normals[good]
        edge_residuals = edge_distance_residuals(
            p3[good], normals[good], target, k, d, edge_sigma_px
        )
        current, _ = opening.solve(
            current,
            k,
            d,
            corner_sigma_px,
            gravity_down_cam,
            gravity_sigma_rad,
            edge_residuals,
            iterations=steps,
        )
        rvec = cv2.Rodrigues(current[:3, :3])[0].ravel()
        final = edge_residuals(rvec, current[:3, 3])[0] * edge_sigma_px
        n_used = int(good.sum())
        rms = float(np.sqrt(np.mean(np.minimum(np.abs(final), 3 * edge_sigma_px) ** 2)))
    return EdgeRefinement(current, n_used, rms, cost_before, base.cost(current))
