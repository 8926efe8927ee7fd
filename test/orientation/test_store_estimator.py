"""The position estimator's view of the city DB: terrain height, the room at a point, door sills,
on a stand-in store."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from cityar_store.errors import StoreError
from cityar_tracker.errors import TrackerError
from cityar_tracker.position.position_estimator import PositionConfig
from cityar_tracker.position.store_estimator import (
    PositionEstimatorByArea,
    RoomFromStore,
    TerrainFromStore,
    door_sills_xy,
)


class StandInStore:
    """Terrain at 2 m for x < 10 m (none beyond); room "r1" for x < 5 m, in a model up to
    x = 20 m; records the points the room was asked for."""

    srid = 25832
    path = "stand-in.sqlite"

    def __init__(self) -> None:
        self.asked: list[tuple[float, float, float]] = []

    def terrain_height(self, x: float, y: float) -> SimpleNamespace:
        if x >= 10.0:
            raise StoreError("no terrain near")
        return SimpleNamespace(terrain_z_map_m=2.0 + 0.1 * x)

    def decide(self, position, in_map_frame: bool) -> SimpleNamespace:
        assert in_map_frame
        self.asked.append(tuple(position))
        if position[0] >= 20.0:
            raise StoreError("outside every city model")
        room = SimpleNamespace(gml_id="r1") if position[0] < 5.0 else None
        return SimpleNamespace(room=room)


def test_the_terrain_height_is_the_stores_and_where_it_has_none_the_last_one():
    terrain = TerrainFromStore(StandInStore())
    assert terrain(12.0, 0.0) == 0.0  # none found yet
    assert terrain(4.0, 0.0) == pytest.approx(2.4)
    assert terrain(12.0, 0.0) == pytest.approx(2.4)  # walked on from known ground
    assert terrain(6.0, 0.0) == pytest.approx(2.6)


def test_the_room_is_asked_for_at_body_height_above_the_terrain():
    store = StandInStore()
    rooms = RoomFromStore(store, TerrainFromStore(store), body_height_m=1.6)
    assert rooms(1.0, 3.0) == "r1"
    assert store.asked == [(1.0, 3.0, pytest.approx(2.1 + 1.6))]
    assert rooms(7.0, 3.0) is None  # in the model, in no room


def test_outside_every_city_model_there_is_no_room():
    store = StandInStore()
    assert RoomFromStore(store, TerrainFromStore(store), body_height_m=1.6)(25.0, 0.0) is None


def test_a_doors_sill_is_its_two_lowest_corners_in_map_xy():
    door = np.array([[1.0, 2.0, 0.1], [1.0, 2.0, 2.2], [1.0, 3.0, 2.2], [1.0, 3.0, 0.0]])
    sills = door_sills_xy([door, door + np.array([5.0, 0.0, 0.0])])
    assert sills.shape == (2, 2, 2)
    assert sorted(map(tuple, sills[0])) == [(1.0, 2.0), (1.0, 3.0)]
    assert sorted(map(tuple, sills[1])) == [(6.0, 2.0), (6.0, 3.0)]
    assert door_sills_xy([]).shape == (0, 2, 2)


def test_a_db_without_a_crs_is_a_tracker_error_that_names_it():
    store = StandInStore()
    store.srid = 0
    with pytest.raises(TrackerError, match=r"stand-in\.sqlite has no CRS"):
        PositionEstimatorByArea(store, PositionConfig(), None)
