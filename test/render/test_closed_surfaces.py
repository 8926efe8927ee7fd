"""Closed surfaces found from the topology, turned to face out; everything else open."""

from __future__ import annotations

import numpy as np

from cityar_render.closed_surfaces import closed_surfaces, near_eye

_CORNERS = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
_FACES = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]


def box(lo, size, rng: np.random.Generator, faces=_FACES) -> np.ndarray:
    """A box as 2 triangles per face, each triangle wound either way at random."""
    p = np.asarray(lo, float) + _CORNERS * np.asarray(size, float)
    tri = np.array([p[[a, b, c]] for a, b, c, _ in faces] + [p[[a, c, d]] for a, _, c, d in faces])
    flip = rng.random(len(tri)) < 0.5
    tri[flip] = tri[flip][:, [0, 2, 1]]
    return tri


def outward(tri: np.ndarray, flip: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Per triangle: its normal after ``flip`` points away from ``centre``."""
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n[flip] *= -1.0
    return np.einsum("ij,ij->i", n, tri.mean(axis=1) - centre) > 0


def test_boxes_are_closed_and_turned_out_whatever_their_winding():
    rng = np.random.default_rng(4)
    boxes = [box((0, 0, 0), (2, 3, 4), rng), box((5, 0, 0), (1, 1, 1), rng)]
    found = closed_surfaces(np.concatenate(boxes))
    assert found.count == 2
    assert np.array_equal(found.surface, np.repeat([0, 1], 12))
    assert outward(boxes[0], found.flip[:12], np.array([1.0, 1.5, 2.0])).all()
    assert outward(boxes[1], found.flip[12:], np.array([5.5, 0.5, 0.5])).all()
    assert np.allclose(found.lo, [[0, 0, 0], [5, 0, 0]])
    assert np.allclose(found.hi, [[2, 3, 4], [6, 1, 1]])


def test_open_non_manifold_flat_and_degenerate_surfaces_are_open():
    rng = np.random.default_rng(5)
    open_box = box((0, 0, 0), (1, 1, 1), rng, faces=_FACES[1:])
    # Two boxes sharing one edge: four triangles on that edge.
    touching = np.concatenate([box((3, 0, 0), (1, 1, 1), rng), box((4, 1, 0), (1, 1, 1), rng)])
    sheet = box((7, 0, 0), (1, 1, 1), rng)[:2]
    two_sided = np.concatenate([sheet, sheet[:, [0, 2, 1]]])  # closed edges, no volume
    degenerate = np.array([[[9.0, 0, 0], [9.0, 0, 0], [9.0, 1, 0]]])
    closed = box((20, 0, 0), (1, 1, 1), rng)
    found = closed_surfaces(np.concatenate([open_box, touching, two_sided, degenerate, closed]))
    assert found.count == 1
    assert np.all(found.surface[:-12] == -1) and not found.flip[:-12].any()
    assert np.all(found.surface[-12:] == 0)


def test_near_eye_is_the_box_within_reach():
    rng = np.random.default_rng(6)
    found = closed_surfaces(box((0, 0, 0), (1, 1, 1), rng))
    assert near_eye(found, np.array([0.5, 0.5, 0.5]), 0.01)[0]  # inside
    assert near_eye(found, np.array([1.05, 0.5, 0.5]), 0.06)[0]
    assert not near_eye(found, np.array([1.05, 0.5, 0.5]), 0.04)[0]
    assert not near_eye(found, np.array([1.04, 1.04, 1.04]), 0.06)[0]  # corner: 0.069 away
