"""Track the camera against the model's edges between door fixes (model-based tracking).

A door fix needs a door in view; between fixes the IMU alone carries the pose, and a phone gyro's
scale error (0.1–0.3 %) turns seven full turns into a 1–2° yaw error (measured on the simulated
60 s look-around: 15 px at 640×480). But the room's own lines — where walls, floor and ceiling
meet, the openings' outlines — are in almost every indoor frame. From the fused pose predicted
at the frame's stamp, the model's visible edges are sampled, projected, and each sample searches
the image along its normal for the nearest intensity step (the 1D search of edge_refinement);
the pose is then solved from those point-to-line distances, the gravity direction and a prior
that holds it near the prediction by the prediction's own uncertainty, with a shrinking search
radius. The result is a model-registered pose like a door fix, for the fusion to take as an
anchor, with the covariance of the solve (the prior included: where the edges leave a direction
open — a plain wall's floor and ceiling lines say nothing of the yaw — it keeps the prior's σ).

A track is refused — the caller keeps the prediction — when too few samples find an edge, when
the share of visible samples that do is low (a wrong prediction, furniture in front of the walls,
a blurred frame), or when the final distances stay large.

Frames: segments in ``map`` (m), image pixels (u right, v down), poses ``t_cam_from_map``,
covariance about ``map`` axes (x y z m, rx ry rz rad) as ``PoseProblem.covariance``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cityar_ros.rigid_transform import invert_rigid
from cityar_tracker.absolute_pose.edge_refinement import (
    edge_distance_residuals,
    normal_search,
    sample_segments,
    visible_samples,
)
from cityar_tracker.absolute_pose.pnp import DOWN_MAP, PoseProblem, dist_coeffs, stacked_residuals


@dataclass(frozen=True)
class EdgeTrackingConfig:
    """``radii_px``: the normal search's half-widths, one solve each, widest first;
    ``min_matches`` and ``min_match_share``: edge samples that must find an image step (count,
    share of the visible ones, at the last radius); ``max_edge_rms_px``: the largest RMS distance
    accepted; ``correlated_samples``: how many neighbouring samples along a line count as one
    independent measurement in the covariance (they share the line's blur and texture)."""

    radii_px: tuple[float, ...] = (10.0, 5.0, 3.0)
    lm_steps_per_radius: int = 5
    edge_sigma_px: float = 1.0
    min_step: float = 8.0
    min_matches: int = 40
    min_match_share: float = 0.65
    max_edge_rms_px: float = 1.2
    correlated_samples: float = 5.0


# The fused pose's uncertainty weighs the prior, clipped: a pose fresh from an anchor claims 0.05°
# where the search must still reach the edges' true place (0.3°: 3 px at 640×480, inside the first
# radius). Not looser: facing one wall, a yaw and a sideways shift fit its lines alike, and with a
# 1° floor the track wandered along that trade (±1°, ±8 cm) where the gyro, its scale learnt by
# the fusion, had the yaw to 0.3° (look-around: fused 0.52 -> 0.46°, 5.5 -> 4.6 cm on one phone,
# 0.64 -> 0.40°, 5.0 -> 4.2 cm on the other). Without a coarse position source the fusion's
# position σ grows by 0.7 m/s while a user stands and looks around — beyond ~15 cm (3° at 3 m) the
# edges are out of the search's reach anyway, and a prior that far off fails the match checks
# rather than being freed by a looser σ.
PRIOR_ROTATION_SIGMA_RAD = (np.radians(0.3), np.radians(3.0))
PRIOR_POSITION_SIGMA_M = (0.05, 0.15)


@dataclass(frozen=True)
class TrackingPrior:
    """Where to track from: ``t_cam_from_map`` and its 1-σ rotation (rad) and position (m), and
    the down direction to hold its tilt (unit, camera_optical)."""

    t_cam_from_map: np.ndarray
    rotation_sigma_rad: float
    position_sigma_m: float
    gravity_down_cam: np.ndarray


def prior_from_fused(
    t_map_from_cam: np.ndarray,
    covariance: np.ndarray,
    r_turn_cam: np.ndarray | None = None,
    r_map_from_cam_filter: np.ndarray | None = None,
) -> TrackingPrior:
    """The fused pose (camera_optical → map, 6×6 covariance x y z rx ry rz) as the prior at a
    frame: turned on by ``r_turn_cam`` (3×3, the camera's rotation from the fused pose's stamp
    to the frame's, in the camera's axes at the former — the fusion may lag the camera), the
    position held, the σ clipped to what the search can use. Down is the orientation filter's
    at the frame (``r_map_from_cam_filter``, its heading unused) where given: the filter's tilt
    is absolute, the fused pose's only what the last track made of it — on a far wall a degree
    of tilt fits the lines as well as centimetres of height, and tracking from its own tilt
    drifted there (1° and 6 cm in the simulated look-around)."""
    t = np.array(t_map_from_cam, dtype=np.float64)
    if r_turn_cam is not None:
        t[:3, :3] = t[:3, :3] @ r_turn_cam
    variances = np.maximum(np.diag(np.asarray(covariance, np.float64).reshape(6, 6)), 0.0)
    rotation = float(np.clip(np.sqrt(np.mean(variances[3:])), *PRIOR_ROTATION_SIGMA_RAD))
    position = float(np.clip(np.sqrt(np.mean(variances[:3])), *PRIOR_POSITION_SIGMA_M))
    r_map_from_cam = t[:3, :3] if r_map_from_cam_filter is None else r_map_from_cam_filter
    down_cam = np.asarray(r_map_from_cam, np.float64).T @ DOWN_MAP
    return TrackingPrior(invert_rigid(t), rotation, position, down_cam)


@dataclass(frozen=True)
class EdgeTrack:
    """The tracked ``t_cam_from_map`` (the prior when refused) and its 6×6 covariance (None when
    refused); the samples that found an edge, their share of the visible ones and RMS distance
    (px); ``message`` says why a track was refused."""

    success: bool
    message: str
    t_cam_from_map: np.ndarray
    covariance: np.ndarray | None
    n_edge_points: int
    match_share: float
    edge_rms_px: float


def pose_prior_residuals(
    t_cam_from_map_prior: np.ndarray, rotation_sigma_rad: float, position_sigma_m: float
):
    """A residual block for ``PoseProblem``: the rotation away from the prior's (rad / σ, the
    small-angle vector of R·R₀ᵀ) and the camera position away from the prior's (m / σ), with
    their Jacobian in (rvec, tvec)."""
    r0 = t_cam_from_map_prior[:3, :3]
    p0 = -r0.T @ t_cam_from_map_prior[:3, 3]

    def prior(rvec: np.ndarray, tvec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r, d_r = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))
        t = np.asarray(tvec, np.float64).ravel()
        m = r @ r0.T
        rotation = 0.5 * np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
        position = -r.T @ t
        jac = np.zeros((6, 6))
        for i in range(3):
            # d_r row i is dR/drvec_i, row-major.
            d_ri = d_r[i].reshape(3, 3)
            dm = d_ri @ r0.T
            jac[:3, i] = 0.5 * np.array(
                [dm[2, 1] - dm[1, 2], dm[0, 2] - dm[2, 0], dm[1, 0] - dm[0, 1]]
            )
            jac[3:, i] = -d_ri.T @ t
        jac[3:, 3:] = -r.T
        residual = np.concatenate(
            [rotation / rotation_sigma_rad, (position - p0) / position_sigma_m]
        )
        jac[:3] /= rotation_sigma_rad
        jac[3:] /= position_sigma_m
        return residual, jac

    return prior


def track_model_edges(
    image_f: np.ndarray,
    k: np.ndarray,
    dist: np.ndarray | None,
    t_cam_from_map_prior: np.ndarray,
    segments_map_m: np.ndarray,
    rotation_sigma_rad: float,
    position_sigma_m: float,
    gravity_down_cam: np.ndarray | None = None,
    gravity_sigma_rad: float = np.radians(2.0),
    config: EdgeTrackingConfig | None = None,
) -> EdgeTrack:
    """Track from the predicted ``t_cam_from_map_prior`` (its 1-σ rotation and position
    uncertainty given) on a grey float image, undistorted or with ``dist``; ``segments_map_m``
    (S×2×3) are the model edges the camera can see (a room's from inside it)."""
    cfg = config or EdgeTrackingConfig()
    d = dist_coeffs(dist)
    no_points = (np.empty((0, 3)), np.empty((0, 2)))
    prior = pose_prior_residuals(t_cam_from_map_prior, rotation_sigma_rad, position_sigma_m)
    points, directions = sample_segments(segments_map_m)

    def refused(message: str, n: int = 0, share: float = 0.0, rms: float = float("nan")):
        return EdgeTrack(False, message, t_cam_from_map_prior, None, n, share, rms)

    current = t_cam_from_map_prior
    edges = None
    n_good, share = 0, 0.0
    for radius in cfg.radii_px:
        p3, uv, normals, _ = visible_samples(
            points, directions, current, k, d, image_f.shape[:2], radius + 2
        )
        if len(p3) < cfg.min_matches:
            return refused(f"{len(p3)} model edge samples in view (< {cfg.min_matches})")
        offset, strength = normal_search(image_f, uv, normals, radius, cfg.min_step)
        good = strength >= cfg.min_step
        n_good, share = int(good.sum()), float(good.mean())
        if n_good < cfg.min_matches:
            return refused(f"{n_good} edge samples matched (< {cfg.min_matches})", n_good, share)
        target = uv[good] + offset[good, None] * normals[good]
        edges = edge_distance_residuals(p3[good], normals[good], target, k, d, cfg.edge_sigma_px)
        blocks = stacked_residuals([edges, prior])
        problem = PoseProblem(*no_points, k, d, 1.0, gravity_down_cam, gravity_sigma_rad, blocks)
        current, _ = problem.solve(current, cfg.lm_steps_per_radius)
    rvec = cv2.Rodrigues(current[:3, :3])[0].ravel()
    distance = edges(rvec, current[:3, 3])[0] * cfg.edge_sigma_px
    rms = float(np.sqrt(np.mean(np.minimum(np.abs(distance), 3 * cfg.edge_sigma_px) ** 2)))
    if share < cfg.min_match_share:
        return refused(f"only {share:.0%} of the visible edge samples matched", n_good, share, rms)
    if rms > cfg.max_edge_rms_px:
        return refused(f"edge RMS {rms:.2f} px (> {cfg.max_edge_rms_px})", n_good, share, rms)
    # With the prior: a direction the edges leave open (a plain wall's floor and ceiling lines
    # say nothing of the yaw) keeps the prior's σ instead of pinv's zero.
    covariance = problem.covariance(current) * cfg.correlated_samples
    message = f"tracked on {n_good} model edge samples ({share:.0%}), RMS {rms:.2f} px"
    return EdgeTrack(True, message, current, covariance, n_good, share, rms)
