"""Texture coordinates of a polygon's render triangles, from CityGML's TexCoordList or TexCoordGen.

Pure numpy. Coordinates ``(s, t)`` are the texture's (0..1 across the image, t up from its bottom
row, repeated outside); points are in the model CRS (m), as the polygon's rings and the
``worldToTexture`` matrix are.

- **TexCoordGen**: ``worldToTexture`` (3×4) maps a homogeneous model point to ``(s·q, t·q, q)``.
- **TexCoordList**: one ``(s, t)`` per ring point. The triangles' vertices are ring points
  (earcut adds none), so each takes the coordinates of the ring point it lies on; a vertex on
  none (a polygon repaired by ``make_valid``) takes those of the affine map fitted to all ring
  points, which is exact for the affine parameterisations textures of planar polygons have.
"""

from __future__ import annotations

import numpy as np

# A triangle vertex within this of a ring point is that point: render vertices are float32 in
# the map frame (~1 mm steps 10 km from the origin), ring points float64.
_SAME_POINT_M = 5e-3


def generated_st(world_to_texture: np.ndarray, points_model_m: np.ndarray) -> np.ndarray:
    """(N, 2) float64 ``(s, t)`` of model points (N, 3) under a TexCoordGen's 3×4 matrix; NaN
    where the point maps to infinity (q = 0)."""
    m = np.asarray(world_to_texture, np.float64).reshape(3, 4)
    p = np.asarray(points_model_m, np.float64).reshape(-1, 3)
    stq = np.c_[p, np.ones(len(p))] @ m.T
    q = stq[:, 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        st = np.where(np.abs(q) > 1e-12, stq[:, :2] / q, np.nan)
    return st


def ring_st_pairs(
    rings_model_m: list[np.ndarray], st_lists: list[np.ndarray]
) -> tuple[np.ndarray, np.ndarray] | None:
    """The ring points (M, 3) and their ``(s, t)`` (M, 2) of a polygon whose TexCoordList gives
    ``st_lists`` (file order). A list is paired with the ring of its place when their point
    counts agree (with or without the closing point), else with the first unpaired ring that
    agrees; None when no list pairs with a ring."""
    points: list[np.ndarray] = []
    coords: list[np.ndarray] = []
    free = list(range(len(rings_model_m)))
    for k, st in enumerate(st_lists):
        st = np.asarray(st, np.float64).reshape(-1, 2)
        candidates = ([k] if k in free else []) + [r for r in free if r != k]
        for r in candidates:
            ring = np.asarray(rings_model_m[r], np.float64).reshape(-1, 3)
            if len(ring) == len(st) or len(ring) == len(st) + 1 or len(ring) + 1 == len(st):
                n = min(len(ring), len(st))
                points.append(ring[:n])
                coords.append(st[:n])
                free.remove(r)
                break
    if not points:
        return None
    return np.concatenate(points), np.concatenate(coords)


def vertex_st(
    vertices_model_m: np.ndarray, ring_points_model_m: np.ndarray, ring_st: np.ndarray
) -> np.ndarray:
    """(N, 2) float64 ``(s, t)`` of triangle vertices (N, 3) from ring points with known
    coordinates: those of the ring point a vertex lies on, else of the fitted affine map."""
    v = np.asarray(vertices_model_m, np.float64).reshape(-1, 3)
    p = np.asarray(ring_points_model_m, np.float64).reshape(-1, 3)
    st = np.asarray(ring_st, np.float64).reshape(-1, 2)
    # Relative to the ring's first point: model coordinates of 1e6 m would square to 1e12.
    v_local, p_local = v - p[0], p - p[0]
    distance2 = ((v_local[:, None, :] - p_local[None, :, :]) ** 2).sum(axis=2)
    nearest = distance2.argmin(axis=1)
    out = st[nearest].copy()
    off = distance2[np.arange(len(v)), nearest] > _SAME_POINT_M**2
    if off.any():
        affine, *_ = np.linalg.lstsq(np.c_[p_local, np.ones(len(p))], st, rcond=None)
        out[off] = np.c_[v_local[off], np.ones(int(off.sum()))] @ affine
    return out
