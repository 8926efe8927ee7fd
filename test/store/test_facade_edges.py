"""CityStore.facade_edges: the outside of the shipped LOD4 building as edges with outward
normals, read from its footprint whatever the rings' order."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely

from cityar_store.city_store import CityStore
from cityar_store.facade_edges import segment_keys


def test_facade_edges_face_out_of_the_footprint_and_roofs_up(lod4_db: Path) -> None:
    with CityStore(lod4_db) as store:
        (footprint,) = store.footprints()
        centre = footprint.polygon_map.centroid
        edges = store.facade_edges(centre.x, centre.y, 50.0)
        far = store.facade_edges(centre.x + 500.0, centre.y, 50.0)
    assert len(far) == 0 and len(edges) >= 12
    assert edges.segments_map_m.shape == (len(edges), 2, 3)
    walls = np.abs(edges.normals_map[:, 2]) < 0.7
    assert walls.any() and (~walls).any()
    # The walls on the footprint's outline face out of it (a reveal's jambs, inside the
    # wall's depth, face across the opening).
    outline = footprint.polygon_map.boundary
    on_outline = walls & (
        shapely.distance(outline, shapely.points(edges.points_map_m[:, :2])) < 1e-3
    )
    assert on_outline.sum() >= 16
    probes = edges.points_map_m[on_outline, :2] + 0.5 * edges.normals_map[on_outline, :2]
    assert not shapely.contains_xy(footprint.polygon_map, probes[:, 0], probes[:, 1]).any()
    assert np.all(edges.normals_map[~walls, 2] > 0)
    np.testing.assert_allclose(np.linalg.norm(edges.normals_map, axis=1), 1.0)
    # Every edge on the building (its roof overhangs the footprint by 0.4 m), none of them
    # between two polygons of one plane.
    x0, y0, x1, y1 = footprint.polygon_map.buffer(0.5).bounds
    xy = edges.segments_map_m.reshape(-1, 3)[:, :2]
    assert np.all((xy >= [x0, y0]) & (xy <= [x1, y1]))
    _, group = np.unique(segment_keys(edges.segments_map_m), axis=0, return_inverse=True)
    for g in np.unique(group):
        normals = edges.normals_map[group.reshape(-1) == g]
        assert len(normals) == 1 or not np.all(normals @ normals[0] > 0.99)


def test_segment_keys_are_the_same_either_way_round() -> None:
    segments = np.array([[[0, 0, 0], [1, 2, 3]], [[1, 2, 3], [0, 0, 0]], [[1, 2, 3], [0, 0, 1]]])
    keys = segment_keys(segments.astype(float))
    np.testing.assert_array_equal(keys[0], keys[1])
    assert not np.array_equal(keys[0], keys[2])
