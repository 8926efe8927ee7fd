"""The Fig 4.5 decision on plain data: an in-memory SelectionSource over lists of boxes."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import pytest
from shapely.geometry import Point, Polygon

from cityar_store.errors import StoreError
from cityar_store.selection import (
    IN_BUILDING,
    IN_ROOM,
    OUTSIDE,
    Box,
    Candidate,
    decide,
)


@dataclass
class ListSource:
    models: list[Candidate]
    buildings: dict[str, list[Candidate]]
    rooms: dict[str, list[Candidate]] = field(default_factory=dict)
    footprints: dict[str, Polygon] = field(default_factory=dict)

    def city_models_near(self, x: float, y: float, radius_m: float) -> Sequence[Candidate]:
        return list(self.models)

    def buildings_near(
        self, city_models: Sequence[Candidate], x: float, y: float, radius_m: float
    ) -> Sequence[Candidate]:
        return [
            b
            for m in city_models
            for b in self.buildings.get(m.gml_id, [])
            if b.box.distance_xy(x, y) <= radius_m
        ]

    def rooms_of(self, building: Candidate) -> Sequence[Candidate]:
        return self.rooms.get(building.gml_id, [])

    def footprint_holds(self, building: Candidate, x: float, y: float) -> bool | None:
        fp = self.footprints.get(building.gml_id)
        return None if fp is None else fp.covers(Point(x, y))


def _source() -> ListSource:
    return ListSource(
        models=[Candidate("city", Box(0, 0, 0, 1000, 1000, 100))],
        buildings={
            "city": [
                Candidate("lod4", Box(100, 100, 0, 110, 105, 5)),
                Candidate("lod2", Box(200, 100, 0, 220, 120, 12)),
                Candidate("L", Box(300, 100, 0, 320, 120, 10)),
                Candidate("far", Box(900, 900, 0, 910, 910, 10)),
            ]
        },
        rooms={"lod4": [Candidate("room", Box(100.2, 100.2, 0.2, 109.8, 104.8, 4.9))]},
        # The L-shaped building's courtyard (x > 310, y > 110) is inside its box, not in it.
        footprints={
            "L": Polygon([(300, 100), (320, 100), (320, 110), (310, 110), (310, 120), (300, 120)])
        },
    )


def test_in_room() -> None:
    d = decide(_source(), 105, 102, 1.6, 100)
    assert (d.case, d.building_id, d.room_id, d.city_model_id) == (IN_ROOM, "lod4", "room", "city")
    assert set(d.buildings_in_radius) == {"lod4", "lod2"}


def test_in_building_without_rooms() -> None:
    d = decide(_source(), 210, 110, 1.6, 100)
    assert (d.case, d.building_id, d.room_id) == (IN_BUILDING, "lod2", "")


def test_in_building_box_but_not_in_a_room_of_it() -> None:
    d = decide(_source(), 100.1, 102, 1.6, 100)
    assert (d.case, d.building_id, d.room_id) == (IN_BUILDING, "lod4", "")


def test_outside_among_buildings() -> None:
    d = decide(_source(), 150, 150, 1.6, 100)
    assert d.case == OUTSIDE and d.building_id == ""
    assert set(d.buildings_in_radius) == {"lod4", "lod2"}


def test_courtyard_of_an_l_shaped_building_is_outside() -> None:
    assert decide(_source(), 315, 115, 1.6, 100).case == OUTSIDE
    assert decide(_source(), 305, 115, 1.6, 100).building_id == "L"


def test_above_the_roof_is_outside() -> None:
    assert decide(_source(), 210, 110, 30.0, 100).case == OUTSIDE


def test_far_away_is_outside_with_nothing_near() -> None:
    d = decide(_source(), 5000, 5000, 0, 100)
    assert (d.case, d.city_model_id, d.building_id, d.room_id) == (OUTSIDE, "", "", "")
    assert d.buildings_in_radius == ()


def test_beside_every_model_the_buildings_within_the_radius_are_near() -> None:
    # 5 m east of the model's edge, 95 m from the building "far": outside, "far" near.
    d = decide(_source(), 1005, 905, 1.6, 100)
    assert (d.case, d.city_model_id) == (OUTSIDE, "")
    assert d.buildings_in_radius == ("far",)
    assert decide(_source(), 1005, 905, 1.6, 50).buildings_in_radius == ()


def test_a_single_buildings_model_has_an_outside() -> None:
    # The model's box is the building's: a step past its wall is outside, not an error.
    box = Box(100, 100, 0, 110, 105, 5)
    source = ListSource(
        models=[Candidate("one", box)], buildings={"one": [Candidate("house", box)]}
    )
    assert decide(source, 105, 102, 1.6, 100).case == IN_BUILDING
    d = decide(source, 111, 102, 1.6, 100)
    assert (d.case, d.buildings_in_radius) == (OUTSIDE, ("house",))


@pytest.mark.parametrize(
    "position", [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (105.0, 102.0, -math.inf)]
)
def test_a_position_that_is_not_finite_is_an_error(position: tuple[float, float, float]) -> None:
    with pytest.raises(StoreError, match="not a finite point"):
        decide(_source(), *position, 100)


@pytest.mark.parametrize("radius", [math.nan, math.inf, -1.0])
def test_a_radius_that_is_no_distance_is_an_error(radius: float) -> None:
    with pytest.raises(StoreError, match="radius"):
        decide(_source(), 105, 102, 1.6, radius)


def test_buildings_of_a_neighbouring_tile_are_in_the_radius() -> None:
    source = ListSource(
        models=[
            Candidate("west", Box(0, 0, 0, 1000, 1000, 100)),
            Candidate("east", Box(1000, 0, 0, 2000, 1000, 100)),
            Candidate("far", Box(5000, 0, 0, 6000, 1000, 100)),
        ],
        buildings={
            "west": [Candidate("w1", Box(950, 500, 0, 960, 510, 10))],
            "east": [Candidate("e1", Box(1040, 500, 0, 1050, 510, 10))],
            "far": [Candidate("f1", Box(5000, 500, 0, 5010, 510, 10))],
        },
    )
    d = decide(source, 990, 505, 1.6, 100)
    assert d.city_model_id == "west" and set(d.buildings_in_radius) == {"w1", "e1"}
