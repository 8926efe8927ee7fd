"""Which facade edges a camera outside sees: polygons turned towards it, not hidden in plan
behind another building, each edge once."""

from __future__ import annotations

import numpy as np
import shapely

from cityar_store.facade_edges import FacadeEdges
from cityar_tracker.absolute_pose.facade_visibility import visible_facade_edges


def _box_walls(x0: float, y0: float, x1: float, y1: float, height_m: float) -> FacadeEdges:
    """The four walls of a box building (map, m), each with its outward normal."""
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    segments, normals, points = [], [], []
    for (ax, ay), (bx, by) in zip(corners, corners[1:] + corners[:1], strict=True):
        ring = np.array([[ax, ay, 0], [bx, by, 0], [bx, by, height_m], [ax, ay, height_m]], float)
        out = np.array([by - ay, ax - bx, 0.0])
        out /= np.linalg.norm(out)
        segments += [[ring[i], ring[(i + 1) % 4]] for i in range(4)]
        normals += [out] * 4
        points += [ring.mean(axis=0)] * 4
    return FacadeEdges(
        np.array(segments), np.array(normals), np.array(points), (shapely.box(x0, y0, x1, y1),)
    )


def _join(*parts: FacadeEdges) -> FacadeEdges:
    return FacadeEdges(
        np.concatenate([p.segments_map_m for p in parts]),
        np.concatenate([p.normals_map for p in parts]),
        np.concatenate([p.points_map_m for p in parts]),
        tuple(f for p in parts for f in p.footprints_map),
    )


def test_a_camera_sees_the_walls_turned_to_it_and_each_edge_once() -> None:
    building = _box_walls(0.0, 0.0, 10.0, 6.0, 5.0)
    camera = np.array([5.0, -8.0, 1.5])  # in front of the south wall (y = 0)
    edges = visible_facade_edges(building, camera)
    assert len(edges) == 4  # the south wall's outline only
    assert np.allclose(edges[:, :, 1], 0.0)
    corner = np.array([-8.0, -8.0, 1.5])  # off the south-west corner: two walls
    edges = visible_facade_edges(building, corner)
    # Two walls' outlines share their vertical edge at (0, 0): 4 + 4 - 1.
    assert len(edges) == 7


def test_a_building_in_front_hides_the_one_behind_it() -> None:
    behind = _box_walls(0.0, 10.0, 10.0, 16.0, 12.0)
    front = _box_walls(3.0, 2.0, 7.0, 5.0, 3.0)
    camera = np.array([5.0, -6.0, 1.5])
    alone = visible_facade_edges(behind, camera)
    both = visible_facade_edges(_join(behind, front), camera)
    assert len(alone) == 4
    # The rear building's south wall stays in sight only where no sight line crosses the front
    # building's footprint: its vertical edges at x = 0 and x = 10 do; the horizontal ones,
    # whose middle lies straight behind the front building, do not.
    behind_edges = both[np.isclose(both[:, 0, 1], 10.0) & np.isclose(both[:, 1, 1], 10.0)]
    assert len(behind_edges) == 2
    assert all(np.isclose(e[0, 0], e[1, 0]) for e in behind_edges)
    assert len(both) == len(behind_edges) + 4
