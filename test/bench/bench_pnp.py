"""Bench: the thesis's synthetic PnP study (3.6.3, Figs 3.19–3.28) with OpenCV, plus the door
case this project uses (four planar corners, IPPE, gravity prior).

Run: ``.venv/bin/pytest test/bench/bench_pnp.py -s -o addopts=""``. Prints tables of mean
translation error (m or mm) and mean rotation error (deg, thesis eq 3.2: the largest angle between
matching axes of the true and estimated rotation), 100 trials per cell, seeded; asserts nothing.

Setup after the thesis: a 3264×2448 px camera, f = 4.0 mm (30.45 mm full-frame: fx = fy =
2761 px), principal point at the centre; object points uniform in [−2, 2]×[−2, 2]×[5, 10] m;
camera positions on a 6×6 m raster (0.5 m spacing) 2, 4 or 6 m in front of the points, looking at
their centre with a random roll and up to 5° of random tilt.
"""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from cityar_ros.rigid_transform import invert_rigid
from cityar_tracker.absolute_pose.pnp import solve_pnp
from cityar_tracker.errors import TrackerError

WIDTH, HEIGHT = 3264, 2448
FX = 30.45 / 36.0 * WIDTH
K = np.array([[FX, 0, WIDTH / 2], [0, FX, HEIGHT / 2], [0, 0, 1.0]])
TRIALS = 100


def _camera(rng: np.random.Generator) -> np.ndarray:
    """t_cam_from_world of a raster camera looking at the point cloud's centre."""
    distance = rng.choice([2.0, 4.0, 6.0])
    raster = np.arange(-3.0, 3.01, 0.5)
    position = np.array([rng.choice(raster), rng.choice(raster), 5.0 - distance])
    forward = np.array([0.0, 0.0, 7.5]) - position
    forward /= np.linalg.norm(forward)
    right = np.cross([0.0, -1.0, 0.0], forward)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    r_world_from_cam = np.stack([right, down, forward], axis=1)
    jitter = cv2.Rodrigues(
        np.concatenate([rng.normal(0, np.radians(2.5), 2), [rng.uniform(-np.pi, np.pi)]])
    )[0]
    r_world_from_cam = r_world_from_cam @ jitter
    t = np.eye(4)
    t[:3, :3] = r_world_from_cam.T
    t[:3, 3] = -r_world_from_cam.T @ position
    return t


def _points(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform([-2, -2, 5], [2, 2, 10], (n, 3))


def _project(t: np.ndarray, points: np.ndarray) -> np.ndarray:
    uv, _ = cv2.projectPoints(points, cv2.Rodrigues(t[:3, :3])[0], t[:3, 3], K, None)
    return uv.reshape(-1, 2)


def _errors(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Translation error (m, eq 3.1: camera positions) and rotation error (deg, eq 3.2)."""
    translation = float(np.linalg.norm(invert_rigid(estimate)[:3, 3] - invert_rigid(truth)[:3, 3]))
    cos = np.clip(np.sum(estimate[:3, :3] * truth[:3, :3], axis=0), -1, 1)
    return translation, float(np.degrees(np.arccos(cos)).max())


def _trial_errors(method, rng, n, noise_px=0.0, noise_m=0.0, outliers=0.0, ransac=False):
    errors, failures = [], 0
    for _ in range(TRIALS):
        truth = _camera(rng)
        points = _points(rng, n)
        uv = _project(truth, points) + rng.normal(0, noise_px, (n, 2))
        if outliers:
            bad = rng.choice(n, round(outliers * n), replace=False)
            uv[bad] = rng.uniform([0, 0], [WIDTH, HEIGHT], (len(bad), 2))
        points_noisy = points + rng.normal(0, noise_m, points.shape)
        try:
            sol = solve_pnp(
                points_noisy,
                uv,
                K,
                method=method,
                ransac=ransac,
                ransac_threshold_px=max(8.0, 3 * noise_px),
                refine=False,
                with_covariance=False,
            )
            errors.append(_errors(sol.t_cam_from_map, truth))
        except TrackerError:
            failures += 1
    e = np.array(errors) if errors else np.full((1, 2), np.nan)
    return float(np.mean(e[:, 0])), float(np.mean(e[:, 1])), failures


def _table(title: str, header: str, rows: list[str]) -> None:
    print(f"\n{title}\n{header}\n" + "\n".join(rows))


@pytest.mark.timeout(1800)
@pytest.mark.parametrize("seed", [0])
def test_pnp_study(seed: int) -> None:
    rng = np.random.default_rng(seed)
    methods4 = ["p3p", "ap3p", "iterative", "epnp", "sqpnp"]
    t0 = time.perf_counter()

    rows = []
    for sigma in [0, 1, 2, 5, 10, 15, 20, 25]:
        cells = [_trial_errors(m, rng, 4, noise_px=sigma) for m in methods4]
        rows.append(
            f"{sigma:>6} | " + " | ".join(f"{t:7.3f} m {r:6.2f}° ({f})" for t, r, f in cells)
        )
    _table(
        "Figs 3.19/3.20 — 4 points, Gaussian noise on the 2D points (σ px): mean translation, "
        "mean rotation (failures; OpenCV's iterative needs 6 non-planar points without a guess). "
        "Thesis: the iterative solution most affected (up to ~16 m at 25 px), P3P/EPnP less.",
        "σ px   | " + " | ".join(f"{m:>22}" for m in methods4),
        rows,
    )

    rows = []
    for n in [10, 50, 100, 500, 1000, 5000, 10000]:
        cells = [_trial_errors(m, rng, n, noise_px=5.0) for m in ("iterative", "epnp", "sqpnp")]
        rows.append(f"{n:>6} | " + " | ".join(f"{1000 * t:8.2f} mm {r:7.4f}°" for t, r, _ in cells))
    _table(
        "Figs 3.21/3.22 — σ 5 px on 2D points, more points. Thesis: ~60 mm at 10 points falling "
        "to a few mm at 10000 (iterative and EPnP alike); rotation 0.3° → ~0.",
        "points | " + " | ".join(f"{m:>22}" for m in ("iterative", "epnp", "sqpnp")),
        rows,
    )

    rows = []
    for sigma_m in [0.01, 0.025, 0.05, 0.075, 0.1]:
        cells = [_trial_errors(m, rng, 4, noise_m=sigma_m) for m in methods4]
        rows.append(
            f"{sigma_m:>6} | " + " | ".join(f"{t:7.3f} m {r:6.2f}° ({f})" for t, r, f in cells)
        )
    _table(
        "Figs 3.23/3.24 — 4 points, Gaussian noise on the 3D points (σ m). Thesis: up to ~5 m "
        "and ~70° for the worst method, no clear trend with σ.",
        "σ m    | " + " | ".join(f"{m:>22}" for m in methods4),
        rows,
    )

    rows = []
    for n in [10, 50, 100, 500, 1000, 5000, 10000]:
        cells = [_trial_errors(m, rng, n, noise_m=0.05) for m in ("iterative", "epnp", "sqpnp")]
        rows.append(f"{n:>6} | " + " | ".join(f"{1000 * t:8.2f} mm {r:7.4f}°" for t, r, _ in cells))
    _table(
        "Figs 3.25/3.26 — σ 0.05 m on 3D points, more points. Thesis: < 0.7 mm, < 0.0014°, "
        "falling with the number of points.",
        "points | " + " | ".join(f"{m:>22}" for m in ("iterative", "epnp", "sqpnp")),
        rows,
    )

    rows = []
    for share in [0.05, 0.10, 0.25, 0.50]:
        cells = []
        for method in ("iterative", "epnp"):
            for ransac in (False, True):
                t, _, f = _trial_errors(
                    method, rng, 500, noise_px=1.0, outliers=share, ransac=ransac
                )
                cells.append(f"{t:8.3f} m ({f})")
        rows.append(f"{int(share * 100):>5} % | " + " | ".join(cells))
    _table(
        "Fig 3.27 — 500 points, σ 1 px, outliers in the 2D points: mean translation error "
        "(failures). Thesis: iterative/EPnP up to ~25 m at 50 %, with RANSAC near 0.",
        "outl.   | "
        + " | ".join(f"{c:>14}" for c in ("iter", "iter+RANSAC", "epnp", "epnp+RANSAC")),
        rows,
    )

    rows = []
    for share in [0.05, 0.10, 0.25, 0.50]:
        cells = []
        for method in ("iterative", "epnp"):
            for ransac in (False, True):
                errors, failures = [], 0
                for _ in range(TRIALS):
                    truth = _camera(rng)
                    points = _points(rng, 500)
                    uv = _project(truth, points) + rng.normal(0, 1.0, (500, 2))
                    bad = rng.choice(500, int(share * 500), replace=False)
                    shifted = points.copy()
                    shifted[bad] += rng.uniform(-2, 2, (len(bad), 3))
                    try:
                        sol = solve_pnp(
                            shifted,
                            uv,
                            K,
                            method=method,
                            ransac=ransac,
                            ransac_threshold_px=8.0,
                            refine=False,
                            with_covariance=False,
                        )
                        errors.append(_errors(sol.t_cam_from_map, truth)[0])
                    except TrackerError:
                        failures += 1
                cells.append(f"{np.mean(errors) if errors else np.nan:8.3f} m ({failures})")
        rows.append(f"{int(share * 100):>5} % | " + " | ".join(cells))
    _table(
        "Fig 3.28 — 500 points, outliers in the 3D points (shifted up to ±2 m): mean translation "
        "error (failures). Thesis: without RANSAC metres, with RANSAC near 0.",
        "outl.   | "
        + " | ".join(f"{c:>14}" for c in ("iter", "iter+RANSAC", "epnp", "epnp+RANSAC")),
        rows,
    )

    # The door case: 4 planar corners of a 1.0 × 2.05 m door, 640×480 camera (fx 512 px),
    # 3–9 m, up to 60° off the door's normal, σ px on the corners; IPPE with and without the
    # gravity prior (1° noise on the measured down direction).
    door = np.array([[0.5, 0, 2.05], [-0.5, 0, 2.05], [-0.5, 0, 0], [0.5, 0, 0]])
    k_door = np.array([[512.0, 0, 319.5], [0, 512.0, 239.5], [0, 0, 1]])
    rows = []
    for sigma in [0.25, 0.5, 1.0]:
        for distance in [3.0, 6.0, 9.0]:
            res = {False: [], True: []}
            for _ in range(TRIALS):
                angle = np.radians(rng.uniform(-60, 60))
                position = np.array(
                    [distance * np.sin(angle), distance * np.cos(angle), rng.uniform(1.3, 1.7)]
                )
                forward = np.array([0, 0, 1.0]) - position
                forward /= np.linalg.norm(forward)
                right = np.cross(forward, [0, 0, 1.0])
                right /= np.linalg.norm(right)
                r_map_from_cam = np.stack([right, np.cross(forward, right), forward], axis=1)
                truth = np.eye(4)
                truth[:3, :3] = r_map_from_cam.T
                truth[:3, 3] = -r_map_from_cam.T @ position
                uv, _ = cv2.projectPoints(
                    door, cv2.Rodrigues(truth[:3, :3])[0], truth[:3, 3], k_door, None
                )
                uv = uv.reshape(-1, 2) + rng.normal(0, sigma, (4, 2))
                down = truth[:3, :3] @ [0, 0, -1.0] + rng.normal(0, np.radians(1.0), 3)
                for with_gravity in (False, True):
                    sol = solve_pnp(
                        door,
                        uv,
                        k_door,
                        method="ippe",
                        gravity_down_cam=down if with_gravity else None,
                        pixel_sigma_px=sigma,
                        with_covariance=False,
                    )
                    res[with_gravity].append(_errors(sol.t_cam_from_map, truth))
            a, b = np.mean(res[False], axis=0), np.mean(res[True], axis=0)
            rows.append(
                f"{sigma:>5} px {distance:>4} m | {100 * a[0]:7.1f} cm {a[1]:5.2f}° | "
                f"{100 * b[0]:7.1f} cm {b[1]:5.2f}°"
            )
    _table(
        "Door case — 4 planar corners, IPPE + LM: without | with the gravity prior (mean). "
        "Thesis (real images, its P3P/EPnP): 17 cm, up to 3°.",
        "noise  dist   | IPPE                | IPPE + gravity",
        rows,
    )

    # Speed per solve (640×480 door case and 500-point clouds), one thread.
    cv2.setNumThreads(1)
    timings = []
    uv = np.array([[300.0, 150], [360, 152], [358, 300], [301, 298]])
    for label, fn in [
        ("IPPE 4 pts + LM", lambda: solve_pnp(door, uv, k_door, with_covariance=False)),
        (
            "IPPE 4 pts + gravity LM + covariance",
            lambda: solve_pnp(door, uv, k_door, gravity_down_cam=np.array([0, 1.0, 0])),
        ),
    ]:
        fn()
        start = time.perf_counter()
        for _ in range(200):
            fn()
        timings.append(f"{label:<40} {1000 * (time.perf_counter() - start) / 200:7.3f} ms")
    _table(
        "Speed (this machine, one thread)",
        "solver                                   per call",
        timings,
    )
    print(f"\nstudy wall time {time.perf_counter() - t0:.1f} s")
