"""The dressing keeps the door polygon's edge where the image shows an edge: the leaf texture
reaches the polygon's edge (no dark band inside), the gap strip starts on the edge and rises
slower than 1 / tan 70°, so it can hide no part of the door up to 70°."""

from __future__ import annotations

import numpy as np

from cityar_sim.procedural_textures import door_leaf
from cityar_sim.scene_dressing import MAX_VIEW_ANGLE_DEG, dress_world
from cityar_sim.sim_world import box_room_world


def test_leaf_texture_reaches_the_polygon_edge():
    """The outermost texels look like the leaf next to them, for every style and colour."""
    rng = np.random.default_rng(3)
    for _ in range(12):
        img = door_leaf(rng, 0.9, 2.05).astype(np.float64)
        for border, inside in (
            (img[0, 4:-4], img[4, 4:-4]),
            (img[-1, 4:-4], img[-5, 4:-4]),
            (img[4:-4, 0], img[4:-4, 4]),
            (img[4:-4, -1], img[4:-4, -5]),
        ):
            assert np.abs(border.mean(axis=0) - inside.mean(axis=0)).max() < 12.0


def test_gap_strip_starts_on_the_door_edge_and_hides_nothing():
    world = box_room_world()
    door = world.doors[0]
    dressed = dress_world(world, np.random.default_rng(0), facing_map_m=[4, 5, 1.5])
    gap_id = next(a.object_id for a in dressed.added if a.kind == "gap")
    gap = next(b for b in dressed.batches if b.name == "gap")
    assert set(gap.object_ids.tolist()) == {gap_id}
    c = door.corners_map_m
    bl, right, up = c[3], c[2] - c[3], c[0] - c[3]
    w, h = np.linalg.norm(right), np.linalg.norm(up)
    right, up = right / w, up / h
    n = door.normal_map / np.linalg.norm(door.normal_map)
    p = gap.positions_map_m.astype(np.float64) - bl
    u, v, rise = p @ right, p @ up, np.abs(p @ n)
    # Distance outside the door's outline in its plane (0 on the edge).
    outside = np.maximum.reduce([-u, u - w, v - h, np.zeros_like(u)])
    on_edge = outside < 1e-4
    assert on_edge.any() and np.all(rise[on_edge] < 1e-4)
    assert np.all(outside >= -1e-6) and not np.any((u > 1e-4) & (u < w - 1e-4) & (v < h - 1e-4))
    slope = rise[~on_edge] / outside[~on_edge]
    assert slope.max() < 1.0 / np.tan(np.radians(MAX_VIEW_ANGLE_DEG))
