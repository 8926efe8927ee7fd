"""CityStore.room_edges: the LOD4 room's wall/floor/ceiling outlines, each edge once, in map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cityar_store.city_store import CityStore
from cityar_store.errors import StoreError


def test_room_edges_outline_the_room(lod4_db: Path) -> None:
    with CityStore(lod4_db) as store:
        room = next(d.room_id for d in store.doors() if d.room_id)
        edges = store.room_edges(room)
        box = store.object_info(room).info
        lo = np.array([box["min_x"], box["min_y"], box["min_z"]]) - store.origin_model_m
        hi = np.array([box["max_x"], box["max_y"], box["max_z"]]) - store.origin_model_m
        with pytest.raises(StoreError, match="not a Room"):
            store.room_edges(store.doors()[0].building_id)
    assert edges.ndim == 3 and edges.shape[1:] == (2, 3) and len(edges) >= 12
    points = edges.reshape(-1, 3)
    assert np.all(points >= lo - 1e-6) and np.all(points <= hi + 1e-6)
    # Each edge once, whichever direction its polygons ran it.
    keys = {tuple(sorted((tuple(np.round(a, 3)), tuple(np.round(b, 3))))) for a, b in edges}
    assert len(keys) == len(edges)
    # The floor's outline is among them: edges lying in the room's lowest plane.
    assert np.sum(np.all(np.isclose(edges[:, :, 2], lo[2], atol=0.05), axis=1)) >= 4
