"""Scoring estimated camera poses against the truth: position and rotation errors, and the
overlay's reprojection error of model points in pixels (what a user sees as misalignment).

Poses are ``camera_optical`` in ``map`` (``r_map_from_cam``, ``p_map_cam_m``), stamps in ns."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation, Slerp


@dataclass(frozen=True)
class PoseTrack:
    """Time-ordered poses: stamps (N,) ns, r_map_from_cam (N,3,3), p_map_cam_m (N,3)."""

    stamps_ns: np.ndarray
    r_map_from_cam: np.ndarray
    p_map_cam_m: np.ndarray

    @staticmethod
    def from_lists(stamps_ns: list[int], rs: list[np.ndarray], ps: list[np.ndarray]) -> PoseTrack:
        order = np.argsort(np.asarray(stamps_ns, dtype=np.int64), kind="stable")
        return PoseTrack(
            np.asarray(stamps_ns, dtype=np.int64)[order],
            np.asarray(rs, dtype=np.float64).reshape(-1, 3, 3)[order],
            np.asarray(ps, dtype=np.float64).reshape(-1, 3)[order],
        )

    def __len__(self) -> int:
        return len(self.stamps_ns)

    def at(self, query_ns: np.ndarray, max_gap_ns: int) -> tuple[np.ndarray, PoseTrack]:
        """The track interpolated at ``query_ns`` (slerp / linear); also the mask of queries that
        lie between two samples no more than ``max_gap_ns`` apart (or hit one exactly)."""
        q = np.asarray(query_ns, dtype=np.int64)
        if len(self) == 0:
            return np.zeros(len(q), bool), PoseTrack(q[:0], np.zeros((0, 3, 3)), np.zeros((0, 3)))
        i = np.clip(np.searchsorted(self.stamps_ns, q), 1, max(len(self) - 1, 1))
        exact = np.isin(q, self.stamps_ns)
        if len(self) == 1:
            ok = exact
            i = np.zeros_like(i)
            r = self.r_map_from_cam[i][ok]
            p = self.p_map_cam_m[i][ok]
            return ok, PoseTrack(q[ok], r, p)
        t0, t1 = self.stamps_ns[i - 1], self.stamps_ns[i]
        ok = exact | ((q >= t0) & (q <= t1) & (t1 - t0 <= max_gap_ns))
        rs, ps = [], []
        for k in np.flatnonzero(ok):
            a, b = i[k] - 1, i[k]
            w = 0.0 if t1[k] == t0[k] else (q[k] - t0[k]) / (t1[k] - t0[k])
            slerp = Slerp([0.0, 1.0], Rotation.from_matrix(self.r_map_from_cam[[a, b]]))
            rs.append(slerp([w])[0].as_matrix())
            ps.append((1 - w) * self.p_map_cam_m[a] + w * self.p_map_cam_m[b])
        return ok, PoseTrack(q[ok], np.array(rs).reshape(-1, 3, 3), np.array(ps).reshape(-1, 3))


def stats(values: np.ndarray) -> dict[str, float]:
    """mean, median, p95 and max of a 1-D array (NaN when empty)."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return {
            "mean": float("nan"),
            "median": float("nan"),
            "p95": float("nan"),
            "max": float("nan"),
        }
    return {
        "mean": float(np.mean(v)),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(np.max(v)),
    }


def pose_errors(
    truth: PoseTrack, estimate: PoseTrack, max_gap_ns: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per estimate: position error (m) and rotation error (deg) against the interpolated truth;
    estimates outside the truth's time span are left out."""
    ok, t = truth.at(estimate.stamps_ns, max_gap_ns)
    r_est = estimate.r_map_from_cam[ok]
    p_est = estimate.p_map_cam_m[ok]
    pos = np.linalg.norm(p_est - t.p_map_cam_m, axis=1)
    rel = Rotation.from_matrix(t.r_map_from_cam).inv() * Rotation.from_matrix(r_est)
    rot = np.rad2deg(rel.magnitude()) if len(r_est) else np.zeros(0)
    return pos, np.atleast_1d(rot)


# How far outside the image (share of its size) a point's pinhole projection may fall: lens
# distortion moves image points by a few per cent, the fold-back of the polynomial by far more.
PINHOLE_MARGIN = 0.15


def reprojection_px(
    truth: PoseTrack,
    estimate: PoseTrack,
    points_map_m: np.ndarray,
    k: np.ndarray,
    dist: np.ndarray,
    image_size: tuple[int, int],
    max_gap_ns: int,
) -> np.ndarray:
    """Per truth frame with an estimate nearby: the mean pixel distance between the model points
    projected with the estimated and with the true pose (points in front of the true camera and
    inside the image only). ``image_size`` is (width, height) px."""
    ok, est = estimate.at(truth.stamps_ns, max_gap_ns)
    width, height = image_size
    out = []
    pts = np.asarray(points_map_m, dtype=np.float64).reshape(-1, 3)
    for r_true, p_true, r_est, p_est in zip(
        truth.r_map_from_cam[ok],
        truth.p_map_cam_m[ok],
        est.r_map_from_cam,
        est.p_map_cam_m,
        strict=True,
    ):
        in_cam = (pts - p_true) @ r_true  # r_cam_from_map = r_map_from_cam^T
        uv_true = _project(pts, r_true, p_true, k, dist)
        # The distortion polynomial folds points far outside the field of view back into the
        # image: a point counts only if its pinhole projection is near the image too.
        depth = np.maximum(in_cam[:, 2], 1e-9)
        uv_pinhole = in_cam[:, :2] / depth[:, None] * np.diag(k)[:2] + k[:2, 2]
        margin = PINHOLE_MARGIN * np.array([width, height])
        visible = (
            (in_cam[:, 2] > 0.1)
            & (uv_true[:, 0] >= 0)
            & (uv_true[:, 0] < width)
            & (uv_true[:, 1] >= 0)
            & (uv_true[:, 1] < height)
            & np.all(uv_pinhole >= -margin, axis=1)
            & np.all(uv_pinhole < np.array([width, height]) + margin, axis=1)
        )
        if not visible.any():
            continue
        uv_est = _project(pts[visible], r_est, p_est, k, dist)
        out.append(float(np.mean(np.linalg.norm(uv_est - uv_true[visible], axis=1))))
    return np.array(out)


def _project(
    pts: np.ndarray, r_map_from_cam: np.ndarray, p_map_cam_m: np.ndarray, k, dist
) -> np.ndarray:
    r_cam_from_map = r_map_from_cam.T
    rvec, _ = cv2.Rodrigues(r_cam_from_map)
    tvec = -r_cam_from_map @ p_map_cam_m
    uv, _ = cv2.projectPoints(
        pts, rvec, tvec, np.asarray(k, np.float64), np.asarray(dist, np.float64)
    )
    return uv.reshape(-1, 2)
