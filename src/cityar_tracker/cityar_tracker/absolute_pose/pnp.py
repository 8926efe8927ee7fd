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

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from cityar_ros.rigid_transform import invert_rigid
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
        return invert_rigid(self.t_cam_from_map)

    @property
    def rvec(self) -> np.ndarray:
        return cv2.Rodrigues(self.t_cam_from_map[:3, :3])[0].ravel()

    @property
    def tvec(self) -> np.ndarray:
        return self.t_cam_from_map[:3, 3].copy()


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
    with_covariance: bool = True,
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
    covariance = problem.covariance(chosen) if with_covariance else np.full((6, 6), np.nan)
    g_err = (
        float("nan") if gravity_down_cam is None else gravity_error_rad(chosen, gravity_down_cam)
    )
    return PnPSolution(chosen, covariance, rms, inliers, g_err, method)


def _in_front(t_cam_from_map: np.ndarray, obj: np.ndarray) -> bool:
    return bool(np.all((t_cam_from_map[:3, :3] @ obj.T)[2] + t_cam_from_map[2, 3] > 0))


def _x_of(t_cam_from_map: np.ndarray) -> np.ndarray:
    return np.concatenate([cv2.Rodrigues(t_cam_from_map[:3, :3])[0].ravel(), t_cam_from_map[:3, 3]])


# A residual block of ``PoseProblem``: (rvec, tvec) → (residuals R, Jacobian R×6).
Extra = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def stacked_residuals(blocks: list[Extra]) -> Extra | None:
    """One residual block made of several (None for none)."""
    if not blocks:
        return None
    if len(blocks) == 1:
        return blocks[0]

    def extra(rvec: np.ndarray, tvec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        parts = [block(rvec, tvec) for block in blocks]
        return np.concatenate([p[0] for p in parts]), np.vstack([p[1] for p in parts])

    return extra


class PoseProblem:
    """Weighted least squares on a camera pose: point reprojection residuals (px / σ), an optional
    gravity prior (the cross product of predicted and measured down / σ_g) and an optional extra
    residual block (e.g. edge distances). Solved by Levenberg–Marquardt in OpenCV's (rvec, tvec)
    with the analytic projection Jacobian of ``cv2.projectPoints``.

    ``extra(rvec, tvec)`` returns (residuals R, Jacobian R×6 with respect to rvec, tvec).
    """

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
        # a × g = −[g]ₓ a: one matrix product per evaluation instead of np.cross, which costs
        # more than the rest of a four-point evaluation.
        self._cross_gravity = (
            None
            if self.gravity is None
            else -np.array(
                [
                    [0.0, -self.gravity[2], self.gravity[1]],
                    [self.gravity[2], 0.0, -self.gravity[0]],
                    [-self.gravity[1], self.gravity[0], 0.0],
                ]
            )
            / gravity_sigma_rad
        )
        self.extra = extra

    def _gravity(self, rvec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gravity residual (3) and its Jacobian (3×3) with respect to rvec."""
        r, d_r = cv2.Rodrigues(rvec.reshape(3, 1))
        # With DOWN_MAP = −z the predicted down is −(third column of R); d_r (3×9): row i is
        # dR/drvec_i, row-major, so its columns 2, 5, 8 hold the third column's derivatives.
        predicted = -r[:, 2]
        d_predicted = -d_r[:, 2::3]
        return self._cross_gravity @ predicted, self._cross_gravity @ d_predicted.T

    def evaluate(self, x: np.ndarray, with_jacobian: bool = True):
        """Residuals (and their Jacobian with respect to x = rvec, tvec)."""
        rvec, tvec = x[:3], x[3:]
        parts, jacs = [], []
        if len(self.obj):
            projected, jac = cv2.projectPoints(self.obj, rvec, tvec, self.k, self.dist)
            parts.append(((projected.reshape(-1, 2) - self.img) / self.pixel_sigma_px).ravel())
            jacs.append(jac[:, :6] / self.pixel_sigma_px)
        if self.gravity is not None:
            g, jg = self._gravity(rvec)
            parts.append(g)
            jacs.append(np.hstack([jg, np.zeros((3, 3))]))
        if self.extra is not None:
            r_extra, j_extra = self.extra(rvec, tvec)
            parts.append(r_extra)
            jacs.append(j_extra)
        r = np.concatenate(parts)
        return (r, np.vstack(jacs)) if with_jacobian else (r, None)

    def residuals(self, t_cam_from_map: np.ndarray) -> np.ndarray:
        return self.evaluate(_x_of(t_cam_from_map), with_jacobian=False)[0]

    def cost(self, t_cam_from_map: np.ndarray) -> float:
        return float(np.sum(self.residuals(t_cam_from_map) ** 2))

    def solve(self, t_cam_from_map: np.ndarray, iterations: int = 30) -> tuple[np.ndarray, float]:
        """Levenberg–Marquardt from ``t_cam_from_map``; the refined pose and its cost."""
        x = _x_of(t_cam_from_map)
        r, j = self.evaluate(x)
        cost = float(r @ r)
        damping = 1e-3
        for _ in range(iterations):
            jtj = j.T @ j
            g = j.T @ r
            improved = converged = False
            for _ in range(10):
                step = -np.linalg.solve(jtj + damping * np.diag(np.diag(jtj) + 1e-12), g)
                r_new, j_new = self.evaluate(x + step)
                new_cost = float(r_new @ r_new)
                if new_cost < cost:
                    # Relative, or absolute where the fit is near exact (a cost of σ² units:
                    # 1e-8 of one is nothing a pose could show).
                    converged = cost - new_cost < max(1e-6 * cost, 1e-8)
                    x, r, j, cost = x + step, r_new, j_new, new_cost
                    damping = max(damping * 0.3, 1e-9)
                    improved = True
                    break
                damping *= 10.0
            if not improved or converged:
                break
        return transform_from_rvec(x[:3], x[3:]), cost

    def covariance(self, t_cam_from_map: np.ndarray) -> np.ndarray:
        """6×6 covariance of the camera pose in map (x y z m, rx ry rz rad about map axes):
        (JᵀJ)⁻¹ of the weighted residuals in (rvec, tvec), scaled up by the residual variance
        when the fit is worse than the σ assumed, propagated to the camera's position and
        map-frame rotation."""
        x0 = _x_of(t_cam_from_map)
        r, j = self.evaluate(x0)
        dof = len(r) - 6
        scale = max(1.0, float(r @ r) / dof) if dof > 0 else 1.0
        cov_x = scale * np.linalg.pinv(j.T @ j)
        r0_map_from_cam = t_cam_from_map[:3, :3].T

        def pose_of(x: np.ndarray) -> np.ndarray:
            r_cam_from_map = cv2.Rodrigues(x[:3].reshape(3, 1))[0]
            position = -r_cam_from_map.T @ x[3:]
            # The steps are tiny: the rotation's log is the skew part (OpenCV rounds it to 0).
            rd = r_cam_from_map.T @ r0_map_from_cam.T
            delta = 0.5 * np.array([rd[2, 1] - rd[1, 2], rd[0, 2] - rd[2, 0], rd[1, 0] - rd[0, 1]])
            return np.concatenate([position, delta])

        jac_pose = np.empty((6, 6))
        for i in range(6):
            step = np.zeros(6)
            step[i] = 1e-6
            jac_pose[:, i] = (pose_of(x0 + step) - pose_of(x0 - step)) / 2e-6
        covariance = jac_pose @ cov_x @ jac_pose.T
        return 0.5 * (covariance + covariance.T)
