"""Which triangles of a soup bound closed solids, and which way each of them faces out.

A closed surface (every edge shared by exactly two of its triangles, consistently orientable,
enclosing a volume) seen from outside hides all of its own back faces: a ray from an outside eye
to a point where it leaves the solid must have entered it before, through a front face. Drawing
such triangles with back-face culling therefore changes nothing in the picture (away from the
near plane, see :func:`near_eye`) while the rasterizer skips about half of them. Model polygons
carry no reliable orientation, so it is found here from the topology: triangles are joined
across shared edges (vertices equal bit for bit), oriented consistently, and each surface is
turned so that its signed volume is positive (normals ``(p1 − p0) × (p2 − p0)`` pointing out).

Everything else (open sheets, non-manifold edges, a surface enclosing no volume, degenerate
triangles) is reported as open: it has to be drawn from both sides.

Units: whatever the positions are in (the renderer's ``map`` metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

# A closed surface whose |signed volume| is below this fraction of its bounding box's volume
# (or of the cube of its diagonal for a flat box) encloses nothing: e.g. a sheet and its
# reversed copy, which pass the edge test.
_MIN_VOLUME_FRACTION = 1e-9


@dataclass(frozen=True)
class ClosedSurfaces:
    """Per triangle: ``surface`` (index of its closed surface, −1 = open) and ``flip`` (True where
    swapping its second and third vertex makes it face out). Per closed surface: its bounding box
    ``lo``/``hi`` (C×3)."""

    surface: np.ndarray
    flip: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @property
    def count(self) -> int:
        """Number of closed surfaces."""
        return len(self.lo)


def closed_surfaces(triangles: np.ndarray) -> ClosedSurfaces:
    """Find the closed surfaces of a T×3×3 triangle soup (see the module docstring)."""
    tri = np.asarray(triangles).reshape(-1, 3, 3)
    n_tri = len(tri)
    vertex = _vertex_index(tri.reshape(-1, 3)).reshape(n_tri, 3)
    degenerate = (
        (vertex[:, 0] == vertex[:, 1])
        | (vertex[:, 1] == vertex[:, 2])
        | (vertex[:, 2] == vertex[:, 0])
    )

    # Half-edges a → b of each proper triangle, keyed by the undirected edge.
    owner = np.repeat(np.flatnonzero(~degenerate), 3)
    v = vertex[~degenerate]
    start = v.ravel()
    end = np.roll(v, -1, axis=1).ravel()
    n_vertex = int(vertex.max()) + 1 if n_tri else 0
    edge = np.minimum(start, end).astype(np.int64) * n_vertex + np.maximum(start, end)
    order = np.argsort(edge, kind="stable")
    edge, owner, start = edge[order], owner[order], start[order]
    _, first, count = np.unique(edge, return_index=True, return_counts=True)

    # A triangle with an edge not shared by exactly one other triangle is on an open surface.
    bad = degenerate.copy()
    bad[owner[np.repeat(count != 2, count)]] = True

    # Join the two triangles of each manifold edge in a graph of (triangle, kept / flipped)
    # nodes: traversed in opposite directions they agree as they are, in the same direction one
    # must flip. A surface then falls into two node classes, one per orientation, unless it is
    # not orientable (a triangle's two nodes in one class).
    pair = first[count == 2]
    a, b = owner[pair], owner[pair + 1]
    agree = start[pair] != start[pair + 1]
    rows = np.concatenate([a, a + n_tri])
    cols = np.concatenate([np.where(agree, b, b + n_tri), np.where(agree, b + n_tri, b)])
    graph = coo_matrix((np.ones(rows.size, np.int8), (rows, cols)), shape=(2 * n_tri,) * 2)
    n_labels, label = connected_components(graph, directed=False)
    kept, flipped = label[:n_tri], label[n_tri:]
    bad |= kept == flipped
    group = np.minimum(kept, flipped)
    flip = kept != group

    # Closed: no triangle of the surface is bad; facing out: positive signed volume.
    bad_group = np.zeros(n_labels, bool)
    bad_group[group[bad]] = True
    members = np.flatnonzero(~bad_group[group])
    candidates, surface = np.unique(group[members], return_inverse=True)
    lo, hi = _boxes(tri[members], surface, len(candidates))
    p = tri[members].astype(np.float64) - ((lo + hi) / 2.0)[surface][:, None, :]
    six_volume = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2]))
    six_volume[flip[members]] *= -1.0
    volume = np.bincount(surface, six_volume, minlength=len(candidates)) / 6.0
    extent = hi - lo
    scale = np.maximum(np.prod(extent, axis=1), 1e-6 * np.sum(extent**2, axis=1) ** 1.5)
    encloses = np.abs(volume) > _MIN_VOLUME_FRACTION * scale
    flip[members] ^= volume[surface] < 0.0

    keep = encloses[surface]
    renumber = np.cumsum(encloses) - 1
    index = np.full(n_tri, -1, np.int64)
    index[members[keep]] = renumber[surface[keep]]
    flip &= index >= 0
    return ClosedSurfaces(surface=index, flip=flip, lo=lo[encloses], hi=hi[encloses])


def _boxes(tri: np.ndarray, group: np.ndarray, n_groups: int) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box (lo, hi: n_groups×3, float64) of the triangles of each group 0…n_groups−1."""
    if n_groups == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    order = np.argsort(group, kind="stable")
    starts = np.searchsorted(group[order], np.arange(n_groups))
    points = tri[order].astype(np.float64)
    lo = np.minimum.reduceat(points.min(axis=1), starts, axis=0)
    hi = np.maximum.reduceat(points.max(axis=1), starts, axis=0)
    return lo.reshape(-1, 3), hi.reshape(-1, 3)


def _vertex_index(points: np.ndarray) -> np.ndarray:
    """Index of each point among the distinct ones (equal as float32 bit patterns)."""
    bits = np.ascontiguousarray(points, dtype=np.float32).view(np.uint32).astype(np.uint64)
    _, xy = np.unique(bits[:, 0] << np.uint64(32) | bits[:, 1], return_inverse=True)
    _, xyz = np.unique(xy.astype(np.uint64) << np.uint64(32) | bits[:, 2], return_inverse=True)
    return xyz.ravel()


def near_eye(surfaces: ClosedSurfaces, eye: np.ndarray, reach: float) -> np.ndarray:
    """Per closed surface: True where its bounding box comes within ``reach`` of ``eye``.

    Culling is exact only for a surface seen from outside whose front faces the near plane does
    not clip: every such clipped point lies within the near plane's corner distance of the eye.
    """
    gap = np.maximum(np.maximum(surfaces.lo - eye, eye - surfaces.hi), 0.0)
    return np.einsum("ij,ij->i", gap, gap) <= reach * reach
