"""Segments of concatenated arrays (the rings of a batch of polygons, the polygons of a batch of
objects): their start offsets, and per-segment minima and maxima.

The minima and maxima use ``reduceat``: ~5× ``np.minimum.at`` over the same rows, which the
reader's worker process, the import's bottleneck, ran on every point.
"""

from __future__ import annotations

import numpy as np


def starts(sizes: np.ndarray) -> np.ndarray:
    """Start offsets of consecutive segments of these sizes."""
    sizes = np.asarray(sizes, dtype=np.intp)
    return np.cumsum(sizes) - sizes


def _reduce(
    ufunc: np.ufunc, empty: float, values: np.ndarray, first: np.ndarray, end: np.ndarray
) -> np.ndarray:
    out = np.full((len(first), values.shape[1]), empty)
    full = end > first
    if full.any():
        # reduceat over [first, end, first, end, …]: the even results are the segments; a NaN
        # row appended keeps an end at len(values) a valid index.
        padded = np.vstack([values, np.full((1, values.shape[1]), np.nan)])
        cuts = np.column_stack([first[full], end[full]]).ravel()
        out[full] = ufunc.reduceat(padded, cuts, axis=0)[::2]
        out[np.isnan(out)] = empty
    return out


def segment_min(values: np.ndarray, first: np.ndarray, end: np.ndarray) -> np.ndarray:
    """(S, D) minimum of rows ``first[s]:end[s]`` of ``values`` (N, D) for each segment s, NaNs
    skipped; inf where a segment has no number."""
    return _reduce(np.fmin, np.inf, values, first, end)


def segment_max(values: np.ndarray, first: np.ndarray, end: np.ndarray) -> np.ndarray:
    """(S, D) maximum of rows ``first[s]:end[s]`` of ``values`` (N, D), NaNs skipped; -inf where
    a segment has no number."""
    return _reduce(np.fmax, -np.inf, values, first, end)
