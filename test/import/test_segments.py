"""Per-segment minima and maxima (segments.py) against a plain loop, NaNs and empty segments."""

from __future__ import annotations

import numpy as np

from cityar_import import segments


def test_segment_bounds_match_a_loop() -> None:
    rng = np.random.default_rng(5)
    sizes = np.array([0, 3, 1, 0, 5, 2, 0, 4, 0])  # empty ones first, between and last
    values = rng.uniform(-10, 10, (sizes.sum(), 3)) + 3e5
    values[[1, 4, 9]] = np.nan  # rows without a number
    values[[5, 6, 7, 8]] = np.nan  # a whole segment of them (the fifth)
    first = segments.starts(sizes)
    lo = segments.segment_min(values, first, first + sizes)
    hi = segments.segment_max(values, first, first + sizes)
    for s, (a, n) in enumerate(zip(first, sizes, strict=True)):
        rows = values[a : a + n]
        rows = rows[~np.isnan(rows).any(axis=1)]
        want_lo = rows.min(axis=0) if len(rows) else np.full(3, np.inf)
        want_hi = rows.max(axis=0) if len(rows) else np.full(3, -np.inf)
        assert np.array_equal(lo[s], want_lo) and np.array_equal(hi[s], want_hi), s


def test_no_segments() -> None:
    empty = segments.starts(np.zeros(0, np.intp))
    assert segments.segment_min(np.zeros((0, 2)), empty, empty).shape == (0, 2)
