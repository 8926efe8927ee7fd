"""Sub-pixel corners of quadrilaterals from line fits of their sides' edges.

Each side of a coarse quadrilateral is sampled at ``samples`` points between 10 % and 90 % of its
length (clear of the corners, where the adjacent side's step interferes). At each point the
image is read along the side's normal within ``search_px``; the edge point is the sub-pixel peak
(parabola through the three samples around the maximum) of the directional derivative,
projected on the side's dominant colour step so that a nearby step of the opposite sense (a
frame's other edge) does not attract. A line is fitted to each side's edge points, weighted by
their step strength and robustly (Huber, iteratively reweighted total least squares), and the
corners are the intersections of adjacent lines. A side without a clear step keeps its coarse
position; a corner that would move further than ``3 × search_px`` keeps its coarse position.

All quadrilaterals of an image are refined together (one image read for all samples).

Pixels: u right, v down, the centre of the top-left pixel is (0, 0); corners in the order
given (the detector's TL, TR, BR, BL).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

# Huber's constant (in units of the residuals' robust scale) for the line fits.
HUBER_K = 1.345
REWEIGHT_ITERATIONS = 4
# A side needs this many edge points for a line fit.
MIN_POINTS = 5
# cv2.remap's output must stay below 32767 (SHRT_MAX) rows and columns: the samples of every
# quadrilateral are laid out in rows of this many (one image read for all, as many rows as
# needed; 128 samples a quadrilateral at the defaults).
REMAP_ROW_SAMPLES = 4096
# Edge points weaker than this (grey levels per pixel, or this share of the side's median
# strength) are not edge points.
MIN_STRENGTH = 4.0
MIN_STRENGTH_RATIO = 0.3


def refine_quads(
    image: np.ndarray, quads_px: np.ndarray, search_px: float, samples: int = 32
) -> np.ndarray:
    """Refined corners (Q×4×2 float64) of the quadrilaterals ``quads_px`` (Q×4×2, px) in
    ``image`` (H×W or H×W×C uint8); see the module docstring."""
    quads = np.asarray(quads_px, dtype=np.float64).reshape(-1, 4, 2)
    if len(quads) == 0:
        return quads.copy()
    radius = max(2, math.ceil(search_px))
    offsets = np.arange(-radius, radius + 1, dtype=np.float64)
    a = quads.reshape(-1, 2)
    b = np.roll(quads, -1, axis=1).reshape(-1, 2)
    length = np.linalg.norm(b - a, axis=1)
    direction = (b - a) / np.maximum(length, 1e-9)[:, None]
    normal = np.stack([-direction[:, 1], direction[:, 0]], axis=1)
    t = np.linspace(0.1, 0.9, samples)
    base = a[:, None] + t[None, :, None] * (b - a)[:, None]  # S×n×2
    grid = base[:, :, None] + offsets[None, None, :, None] * normal[:, None, None]  # S×n×K×2
    s, n, k = grid.shape[:3]
    profile = _sample(image, grid.reshape(-1, 2)).reshape(s, n, k, -1)
    derivative = 0.5 * (profile[:, :, 2:] - profile[:, :, :-2])  # S×n×(K−2)×C
    step = derivative.sum(axis=(1, 2))
    step /= np.maximum(np.linalg.norm(step, axis=1, keepdims=True), 1e-9)
    response = np.einsum("snkc,sc->snk", derivative, step)
    peak = response.argmax(axis=2)
    strength = np.take_along_axis(response, peak[..., None], axis=2)[..., 0]
    valid = (peak > 0) & (peak < k - 3)
    floor = np.maximum(MIN_STRENGTH, MIN_STRENGTH_RATIO * np.median(strength, axis=1))
    valid &= strength > floor[:, None]
    p = np.clip(peak, 1, k - 4)
    y0 = np.take_along_axis(response, (p - 1)[..., None], axis=2)[..., 0]
    y1 = np.take_along_axis(response, p[..., None], axis=2)[..., 0]
    y2 = np.take_along_axis(response, (p + 1)[..., None], axis=2)[..., 0]
    # Gaussian peak: a parabola through the logarithms (a blurred step's derivative is close to
    # a Gaussian; a parabola through the values pulls toward the sample grid by ~0.1 px).
    l0, l1, l2 = (np.log(np.maximum(y, 1e-6)) for y in (y0, y1, y2))
    denom = l0 - 2 * l1 + l2
    delta = np.where(denom < -1e-9, 0.5 * (l0 - l2) / np.where(denom < -1e-9, denom, -1.0), 0.0)
    # Derivative index i sits at profile offset i + 1.
    offset = offsets[p + 1] + np.clip(delta, -0.5, 0.5)
    points = base + offset[..., None] * normal[:, None]
    weight = np.where(valid, np.maximum(strength, 0.0), 0.0)
    origin, line_dir = _fit_lines(points, weight)
    fitted = valid.sum(axis=1) >= MIN_POINTS
    origin = np.where(fitted[:, None], origin, a)
    line_dir = np.where(fitted[:, None], line_dir, direction)
    # Corner j is where side j−1 (ending at j) meets side j (starting at j).
    o = origin.reshape(-1, 4, 2)
    d = line_dir.reshape(-1, 4, 2)
    o_prev, d_prev = np.roll(o, 1, axis=1), np.roll(d, 1, axis=1)
    cross = d_prev[..., 0] * d[..., 1] - d_prev[..., 1] * d[..., 0]
    diff = o - o_prev
    with np.errstate(divide="ignore", invalid="ignore"):
        along = (diff[..., 0] * d[..., 1] - diff[..., 1] * d[..., 0]) / cross
    corners = o_prev + along[..., None] * d_prev
    keep = (
        (np.abs(cross) > 1e-9)
        & np.all(np.isfinite(corners), axis=2)
        & (np.linalg.norm(corners - quads, axis=2) <= 3 * radius)
    )
    return np.where(keep[..., None], corners, quads)


def _sample(image: np.ndarray, points_px: np.ndarray) -> np.ndarray:
    """Bilinear samples (N×C float64, border replicated) of ``image`` at ``points_px`` (N×2,
    u v), in one cv2.remap over a map of rows of ``REMAP_ROW_SAMPLES``."""
    n = len(points_px)
    cols = min(n, REMAP_ROW_SAMPLES)
    rows = -(-n // cols)
    maps = np.zeros((rows * cols, 2), np.float32)
    maps[:n] = points_px
    sampled = cv2.remap(
        image, maps.reshape(rows, cols, 2), None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    return sampled.reshape(rows * cols, -1)[:n].astype(np.float64)


def _fit_lines(points: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Robust weighted total-least-squares lines through S sets of points (S×n×2, weights S×n,
    0 = unused): a point on each line and its unit direction (S×2 each)."""
    w = weight.copy()
    centre = np.zeros((len(points), 2))
    direction = np.tile([1.0, 0.0], (len(points), 1))
    for _ in range(REWEIGHT_ITERATIONS):
        total = np.maximum(w.sum(axis=1), 1e-12)
        centre = (w[..., None] * points).sum(axis=1) / total[:, None]
        d = points - centre[:, None]
        cxx = (w * d[..., 0] ** 2).sum(axis=1)
        cyy = (w * d[..., 1] ** 2).sum(axis=1)
        cxy = (w * d[..., 0] * d[..., 1]).sum(axis=1)
        angle = 0.5 * np.arctan2(2 * cxy, cxx - cyy)
        direction = np.stack([np.cos(angle), np.sin(angle)], axis=1)
        residual = np.abs(d[..., 0] * direction[:, 1, None] - d[..., 1] * direction[:, 0, None])
        scale = 1.4826 * _median_of_used(residual, weight > 0)
        limit = HUBER_K * np.maximum(scale, 0.05)[:, None]
        w = weight * np.minimum(1.0, limit / np.maximum(residual, 1e-12))
    return centre, direction


def _median_of_used(values: np.ndarray, used: np.ndarray) -> np.ndarray:
    """Row medians (S) of ``values`` (S×n) over the ``used`` entries; 1 for a row with none."""
    ordered = np.sort(np.where(used, values, np.inf), axis=1)
    count = used.sum(axis=1)
    rows = np.arange(len(values))
    lo = ordered[rows, np.maximum(count - 1, 0) // 2]
    hi = ordered[rows, np.maximum(count, 1) // 2 - (count == 0)]
    return np.where(count > 0, 0.5 * (lo + hi), 1.0)
