"""The edge mask's flat (row-major) comparisons equal the plain 2D slicing they replace."""

from __future__ import annotations

import numpy as np
import pytest

from cityar_render.overlay import _object_boundaries, _same_id_at_span


def _boundaries_2d(ids: np.ndarray, background: np.ndarray) -> np.ndarray:
    edges = np.zeros(ids.shape, bool)
    change = ids[:, :-1] != ids[:, 1:]
    edges[:, :-1] = change
    change &= background[:, :-1]
    edges[:, 1:] |= change
    change = ids[:-1, :] != ids[1:, :]
    edges[:-1, :] |= change
    change &= background[:-1, :]
    edges[1:, :] |= change
    return edges


def _same_2d(ids: np.ndarray, span: int, vertical: bool) -> np.ndarray:
    same = np.zeros(ids.shape, bool)
    s = span
    if vertical:
        same[s:-s] = (ids[: -2 * s] == ids[s:-s]) & (ids[2 * s :] == ids[s:-s])
    else:
        same[:, s:-s] = (ids[:, : -2 * s] == ids[:, s:-s]) & (ids[:, 2 * s :] == ids[:, s:-s])
    return same


@pytest.mark.parametrize("shape", [(1, 1), (1, 9), (9, 1), (7, 7), (31, 47), (48, 64)])
def test_object_boundaries_match_the_2d_definition(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(shape[0] * 100 + shape[1])
    # Few ids: long runs, so both changes and equal neighbours occur, also across row ends.
    ids = rng.integers(0, 3, shape).astype(np.int32)
    background = ids == 0
    np.testing.assert_array_equal(
        _object_boundaries(ids, background), _boundaries_2d(ids, background)
    )


@pytest.mark.parametrize("shape", [(16, 7), (8, 13), (31, 47)])
@pytest.mark.parametrize("vertical", [False, True])
def test_same_id_at_span_matches_the_2d_definition(shape: tuple[int, int], vertical: bool) -> None:
    rng = np.random.default_rng(shape[0] * 100 + shape[1])
    ids = rng.integers(0, 2, shape).astype(np.int32)
    span = 3
    same = _same_id_at_span(ids, span * shape[1] if vertical else span)
    if vertical:
        same[:span] = same[-span:] = False
    else:
        same[:, :span] = same[:, -span:] = False
    assert same.any()
    np.testing.assert_array_equal(same, _same_2d(ids, span, vertical))
