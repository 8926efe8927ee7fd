"""Camera pose from 2D/3D point correspondences (thesis 3.6.3, 4.3.2) with OpenCV.

Methods: IPPE for the four planar corners of a door (both solutions of the planar ambiguity are
returned by OpenCV; the one whose down direction agrees with the measured gravity wins), the
thesis's P3P, EPnP and iterative (Levenberg–Marquardt) solvers, SQPnP, each optionally inside
RANSAC when more points exist; then ``cv2.solvePnPRefineLM`` and a covariance from the
reprojection Jacobian.

Frames: object points in ``map`` (m), image points in pixels of the distorted image; the result
``t_cam_from_map`` maps map points into ``camera_optical`` (OpenCV's rvec/tvec).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from cityar_tracker.errors import TrackerError

PNP_METHODS: dict[str, int] = {
    "ippe": cv2.SOLVEPNP_IPPE,
    "p3p": cv2.SOLVEPNP_P3P,
    "ap3p": cv2.SOLVEPNP_AP3P,
    "epnp": cv2.SOLVEPNP_EPNP,
    "iterative": cv2.SOLVEPNP_ITERATIVE,
    "sqpnp": cv2.SOLVEPNP_SQPNP,
}
DOWN_MAP = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class PnPSolution:
    """A camera pose: ``t_cam_from_map`` 4×4; ``covariance`` 6×6 of the camera's pose in map
    (x y z in m, then rotation about map x y z in rad, the PoseWithCovariance convention);
    ``rms_px`` the RMS reprojection error of the inliers; ``inliers`` their indices;
    ``gravity_error_rad`` the angle between predicted and measured down (NaN without gravity)."""

    t_cam_from_map: np.ndarray
    covariance: np.ndarray
    rms_px: float
    inliers: np.ndarray
    gravity_error_rad: float
    method: str

    @property
    def t_map_from_cam(self) -> np.ndarray:
        return invert_transform(self.t_cam_from_map)

    @property
    def rvec(self) -> np.ndarray:
        return cv2.Rodrigues(self.t_cam_from_map[:3, :3])[0].ravel()

    @property
    def tvec(self) -> np.ndarray:
        return self.t_cam_from_map[:3, 3].copy()


def invert_transform(t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return out


def transform_from_rvec(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]
    t[:3, 3] = np.asarray(tvec, dtype=np.float64).ravel()
    return t


def gravity_error_rad(t_cam_from_map: np.ndarray, gravity_down_cam: np.ndarray) -> float:
    """Angle between the pose's down direction in camera_optical and the measured one (rad)."""
    predicted = t_cam_from_map[:3, :3] @ DOWN_MAP
    measured = np.asarray(gravity_down_cam, dtype=np.float64)
    cos = float(predicted @ measured / max(np.linalg.norm(measured), 1e-12))
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def reprojection_errors_px(
    t_cam_from_map: np.ndarray,
    points_map_m: np.ndarray,
    points_px: np.ndarray,
    k: np.ndarray,
    dist: np.ndarray | None,
) -> np.ndarray:
    """Per-point reprojection error (px)."""
    rvec = cv2.Rodrigues(t_cam_from_map[:3, :3])[0]
    projected, _ = cv2.projectPoints(
        np.asarray(points_map_m, np.float64), rvec, t_cam_from_map[:3, 3], k, dist_coeffs(dist)
    )
    return np.linalg.norm(projected.reshape(-1, 2) - np.asarray(points_px).reshape(-1, 2), axis=1)


def dist_coeffs(dist: np.ndarray | None) -> np.ndarray:
    return np.zeros(5) if dist is None else np.asarray(dist, dtype=np.float64).ravel()


def solve_pnp(
    points_map_m: np.ndarray,
    points_px: np.ndarray,
    k: np.ndarray,
    dist: np.ndarray | None = None,
    method: str = "ippe",
    ransac: bool = False,
    gravity_down_cam: np.ndarray | None = None,
    gravity_sigma_rad: float = np.radians(1.0),
    refine: bool = True,
    pixel_sigma_px: float = 1.0,
    ransac_threshold_px: float = 3.0,
    seed: int = 0,
) -> PnPSolution:
    """Pose of the camera from N ≥ 4 correspondences (N×3 map m, N×2 px).

    ``gravity_down_cam`` (the Earth's down in camera_optical, from the orientation filter, with
    ``gravity_sigma_rad`` uncertainty) picks among the solutions OpenCV returns (IPPE's planar
    ambiguity, P3P's roots) and is kept as a prior in the Levenberg–Marquardt refinement: four
    corners of a distant door fix roll and pitch poorly, gravity fixes them well. Without
    gravity the refinement is ``cv2.solvePnPRefineLM``. Raises TrackerError when no pose exists.
    """
    if method not in PNP_METHODS:
        raise TrackerError(f"unknown PnP method {method!r}; use one of {sorted(PNP_METHODS)}")
    obj = np.ascontiguousarray(np.asarray(points_map_m, np.float64).reshape(-1, 3))
    img = np.ascontiguousarray(np.asarray(points_px, np.float64).reshape(-1, 2))
    if len(obj) != len(img) or len(obj) < 4:
        raise TrackerError(f"PnP needs at least 4 matching points, got {len(obj)} and {len(img)}")
    k = np.asarray(k, np.float64)
    d = dist_coeffs(dist)
    flag = PNP_METHODS[method]
    inliers = np.arange(len(obj))
    candidates: list[np.ndarray] = []
    if ransac and len(obj) > 4:
        cv2.setRNGSeed(seed)
        ok, rvec, tvec, found = cv2.solvePnPRansac(
            obj,
            img,
            k,
            d,
            iterationsCount=200,
            reprojectionError=ransac_threshold_px,
            confidence=0.999,
            flags=cv2.SOLVEPNP_EPNP if method in ("ippe", "p3p", "ap3p") else flag,
        )
        if not ok or found is None or len(found) < 4:
            raise TrackerError("RANSAC PnP found no consistent pose")
        inliers = found.ravel()
        candidates.append(transform_from_rvec(rvec, tvec))
    else:
        try:
            _, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, k, d, flags=flag)
        except cv2.error as err:
            raise TrackerError(f"PnP ({method}) failed: {err.msg.strip()}") from None
        candidates = [transform_from_rvec(r, t) for r, t in zip(rvecs, tvecs, strict=True)]
    candidates = [c for c in candidates if np.all(np.isfinite(c)) and _in_front(c, obj[inliers])]
    if not candidates:
        raise TrackerError(f"PnP ({method}) found no pose with the points in front of the camera")
    obj_in, img_in = obj[inliers], img[inliers]
    problem = PoseProblem(obj_in, img_in, k, d, pixel_sigma_px, gravity_down_cam, gravity_sigma_rad)
    if gravity_down_cam is not None:
        # Refine every candidate under the gravity prior; the lowest cost wins.
        solved = [problem.solve(c) if refine else (c, problem.cost(c)) for c in candidates]
        chosen = min(solved, key=lambda s: s[1])[0]
    else:
        chosen = min(candidates, key=problem.cost)
        if refine:
            rvec = cv2.Rodrigues(chosen[:3, :3])[0]
            tvec = chosen[:3, 3].reshape(3, 1).copy()
            rvec, tvec = cv2.solvePnPRefineLM(obj_in, img_in, k, d, rvec, tvec)
            chosen = transform_from_rvec(rvec, tvec)
    errors = reprojection_errors_px(chosen, obj_in, img_in, k, d)
    rms = float(np.sqrt(np.mean(errors**2)))
    covariance = problem.covariance(chosen)
    g_err = (
        float("nan") if gravity_down_cam is None else gravity_error_rad(chosen, gravity_down_cam)
    )
    return PnPSolution(chosen, covariance, rms, inliers, g_err, method)


def _in_front(t_cam_from_map: np.ndarray, obj: np.ndarray) -> bool:
    return bool(np.all((t_cam_from_map[:3, :3] @ obj.T)[2] + t_cam_from_map[2, 3] > 0))


def perturb(t_cam_from_map: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The pose moved by x = (camera position offset in map (m), rotation vector about map axes
    (rad)) — the parametrisation of the covariance (PoseWithCovariance convention)."""
    t_map_from_cam = invert_transform(t_cam_from_map)
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(x[3:]).as_matrix() @ t_map_from_cam[:3, :3]
    out[:3, 3] = t_map_from_cam[:3, 3] + x[:3]
    return invert_transform(out)


class PoseProblem:
    """Weighted least squares on a camera pose: point reprojection residuals (px / σ), an optional
    gravity prior (the cross product of predicted and measured down / σ_g) and optional extra
    residual blocks (e.g. edge distances) given as functions of t_cam_from_map."""

    def __init__(
        self,
        points_map_m: np.ndarray,
        points_px: np.ndarray,
        k: np.ndarray,
        dist: np.ndarray | None,
        pixel_sigma_px: float = 1.0,
        gravity_down_cam: np.ndarray | None = None,
        gravity_sigma_rad: float = np.radians(1.0),
        extra=None,
    ) -> None:
        self.obj = np.asarray(points_map_m, np.float64).reshape(-1, 3)
        self.img = np.asarray(points_px, np.float64).reshape(-1, 2)
        self.k = k
        self.dist = dist_coeffs(dist)
        self.pixel_sigma_px = pixel_sigma_px
        self.gravity = (
            None
            if gravity_down_cam is None
            else np.asarray(gravity_down_cam, np.float64) / np.linalg.norm(gravity_down_cam)
        )
        self.gravity_sigma_rad = gravity_sigma_rad
        self.extra = extra

    def residuals(self, t_cam_from_map: np.ndarray) -> np.ndarray:
        rvec = cv2.Rodrigues(t_cam_from_map[:3, :3])[0]
        projected, _ = cv2.projectPoints(self.obj, rvec, t_cam_from_map[:3, 3], self.k, self.dist)
        parts = [((projected.reshape(-1, 2) - self.img) / self.pixel_sigma_px).ravel()]
        if self.gravity is not None:
            predicted = t_cam_from_map[:3, :3] @ DOWN_MAP
            parts.append(np.cross(predicted, self.gravity) / self.gravity_sigma_rad)
        if self.extra is not None:
            parts.append(self.extra(t_cam_from_map))
        return np.concatenate(parts)

    def cost(self, t_cam_from_map: np.ndarray) -> float:
        return float(np.sum(self.residuals(t_cam_from_map) ** 2))

    def jacobian(self, t_cam_from_map: np.ndarray, step: float = 1e-6) -> np.ndarray:
        columns = []
        for i in range(6):
            dx = np.zeros(6)
            dx[i] = step
            plus = self.residuals(perturb(t_cam_from_map, dx))
            minus = self.residuals(perturb(t_cam_from_map, -dx))
            columns.append((plus - minus) / (2 * step))
        return np.stack(columns, axis=1)

    def solve(self, t_cam_from_map: np.ndarray, iterations: int = 20) -> tuple[np.ndarray, float]:
        """Levenberg–Marquardt from ``t_cam_from_map``; the refined pose and its cost."""
        current = t_cam_from_map
        r = self.residuals(current)
        cost = float(r @ r)
        damping = 1e-3
        for _ in range(iterations):
            j = self.jacobian(current)
            jtj = j.T @ j
            g = j.T @ r
            improved = False
            for _ in range(8):
                step = -np.linalg.solve(jtj + damping * np.diag(np.diag(jtj) + 1e-9), g)
                candidate = perturb(current, step)
                r_new = self.residuals(candidate)
                new_cost = float(r_new @ r_new)
                if new_cost < cost:
                    current, r, damping, improved = candidate, r_new, damping * 0.3, True
                    done = cost - new_cost < 1e-10 * max(cost, 1e-12)
                    cost = new_cost
                    break
                damping *= 10.0
            if not improved or done:
                break
        return current, cost

    def covariance(self, t_cam_from_map: np.ndarray) -> np.ndarray:
        """6×6 covariance of the camera pose in map (x y z m, rx ry rz rad about map axes):
        (JᵀJ)⁻¹ of the weighted residuals, scaled up by the residual variance when the fit is
        worse than the σ assumed."""
        j = self.jacobian(t_cam_from_map)
        r = self.residuals(t_cam_from_map)
        dof = len(r) - 6
        scale = max(1.0, float(r @ r) / dof) if dof > 0 else 1.0
        covariance = scale * np.linalg.pinv(j.T @ j)
        return 0.5 * (covariance + covariance.T)
