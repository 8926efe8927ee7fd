"""The thesis's selection decision (Fig 4.5) over any source of bounding boxes.

Semantic hierarchy first, geometric tests last: the city models whose box holds the position;
the buildings of the city models near the position (a tiled city has one model per tile) within
the radius are the candidates, the building whose box holds it, that building's
rooms, the room whose box holds it. Only then is a building's footprint tested (a box is coarse
for L-shaped buildings). A position in no city model's box is ``outside``, with the buildings of
the models near it within the radius (none when no model is near): a single building's model
has no "outside" of its own, and a user walking past a model's edge is still somewhere. Only a
position (or radius) that is no finite number is an error. The source behind
:class:`SelectionSource` answers from indices; this module holds the decision, so it reads like
the activity diagram and is tested on plain data.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

from cityar_store.errors import StoreError

# A standing or walking user may be a little below a building's lowest modelled point (terrain
# slope, floor slab); below this many metres under its box the position is not in the building.
BELOW_BUILDING_TOLERANCE_M = 1.0

OUTSIDE = "outside"
IN_BUILDING = "in_building"
IN_ROOM = "in_room"


class Box(NamedTuple):
    """Axis-aligned box in one frame (m): (xmin, ymin, zmin, xmax, ymax, zmax). A tuple: a
    wide selection makes thousands of them."""

    xmin: float
    ymin: float
    zmin: float
    xmax: float
    ymax: float
    zmax: float

    def holds_xy(self, x: float, y: float) -> bool:
        return self.xmin <= x <= self.xmax and self.ymin <= y <= self.ymax

    def holds(self, x: float, y: float, z: float, below_m: float = 0.0) -> bool:
        return self.holds_xy(x, y) and self.zmin - below_m <= z <= self.zmax

    def distance_xy(self, x: float, y: float) -> float:
        """Horizontal distance from (x, y) to the box (0 inside), m."""
        dx = max(self.xmin - x, 0.0, x - self.xmax)
        dy = max(self.ymin - y, 0.0, y - self.ymax)
        return (dx * dx + dy * dy) ** 0.5

    @property
    def volume(self) -> float:
        return (self.xmax - self.xmin) * (self.ymax - self.ymin) * max(self.zmax - self.zmin, 1e-9)


class Candidate(NamedTuple):
    """An object a selection step considers: its gml:id, bounding box and the source's own key
    for it (a row id; -1 when the source has none)."""

    gml_id: str
    box: Box
    key: int = -1


class SelectionSource(Protocol):
    """What the decision asks of a city database (all in one frame, metres)."""

    def city_models_near(self, x: float, y: float, radius_m: float) -> Sequence[Candidate]:
        """City models whose box is within ``radius_m`` of (x, y) (a superset is fine)."""
        ...

    def buildings_near(
        self, city_models: Sequence[Candidate], x: float, y: float, radius_m: float
    ) -> Sequence[Candidate]:
        """Top-level buildings of these city models whose box is within ``radius_m`` of (x, y)."""
        ...

    def rooms_of(self, building: Candidate) -> Sequence[Candidate]:
        """Rooms of a building (its parts' rooms included)."""
        ...

    def footprint_holds(self, building: Candidate, x: float, y: float) -> bool | None:
        """Whether the building's footprint holds (x, y); None when it has no footprint."""
        ...


@dataclass(frozen=True)
class SelectionDecision:
    """Where a position is: the case and the objects that decided it. ``city_models`` hold the
    position, smallest first (none: the position is outside every model, ``city_model_id`` is
    ""); ``near`` are the buildings within the radius."""

    case: str
    city_models: tuple[Candidate, ...]
    building: Candidate | None = None
    room: Candidate | None = None
    near: tuple[Candidate, ...] = field(default_factory=tuple)

    @property
    def city_model_id(self) -> str:
        return self.city_models[0].gml_id if self.city_models else ""

    @property
    def building_id(self) -> str:
        return self.building.gml_id if self.building else ""

    @property
    def room_id(self) -> str:
        return self.room.gml_id if self.room else ""

    @property
    def buildings_in_radius(self) -> tuple[str, ...]:
        return tuple(b.gml_id for b in self.near)


def decide(
    source: SelectionSource, x: float, y: float, z: float, radius_m: float
) -> SelectionDecision:
    """Fig 4.5: which case a position (x, y, z) is in, within ``radius_m`` (m, ≥ 0).
    StoreError only for a position or radius that is not a finite number."""
    if not all(map(math.isfinite, (x, y, z))):
        raise StoreError(f"position ({x}, {y}, {z}) is not a finite point: no selection")
    if not math.isfinite(radius_m) or radius_m < 0:
        raise StoreError(f"radius {radius_m} m is not a finite distance ≥ 0: no selection")
    around = [
        m for m in source.city_models_near(x, y, radius_m) if m.box.distance_xy(x, y) <= radius_m
    ]
    models = tuple(sorted((m for m in around if m.box.holds_xy(x, y)), key=lambda c: _area(c.box)))
    # A city split into tiles (one CityModel per file) still shows the neighbouring tile's
    # buildings within the radius: the models near the position give the candidates. So does
    # a position beside every model (past a single building's model's edge).
    near = tuple(source.buildings_near(around, x, y, radius_m)) if around else ()
    if not models:
        # In no city model's box, so in none of its buildings' (the importer widens a model's
        # envelope until it holds its features): outside, with whatever is near.
        return SelectionDecision(OUTSIDE, models, None, None, near)
    holding = sorted(
        (b for b in near if b.box.holds(x, y, z, below_m=BELOW_BUILDING_TOLERANCE_M)),
        key=lambda b: b.box.volume,
    )
    for building in holding:
        if source.footprint_holds(building, x, y) is False:
            continue
        rooms = sorted(
            (r for r in source.rooms_of(building) if r.box.holds(x, y, z)),
            key=lambda r: r.box.volume,
        )
        return SelectionDecision(
            IN_ROOM if rooms else IN_BUILDING, models, building, rooms[0] if rooms else None, near
        )
    return SelectionDecision(OUTSIDE, models, None, None, near)


def _area(box: Box) -> float:
    return (box.xmax - box.xmin) * (box.ymax - box.ymin)
