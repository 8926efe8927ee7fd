"""A Room modelled by its own lod4Solid only (no boundary surfaces): the selection in it shows
the room's own polygons and what is in the room, imported with the real importer."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cityar_import.importer import import_files
from cityar_store.city_store import CityStore

X, Y, Z = 500000.0, 5600000.0, 50.0
# The room: a 4 m × 3 m × 2.5 m box at (X, Y, Z); the table top 1 m² at 0.75 m in it.
ROOM = (4.0, 3.0, 2.5)
TABLE_Z = 0.75


def _polygon(*points: tuple[float, float, float]) -> str:
    ring = [*points, points[0]]
    pos = " ".join(f"{X + x} {Y + y} {Z + z}" for x, y, z in ring)
    return (
        "<gml:surfaceMember><gml:Polygon><gml:exterior><gml:LinearRing>"
        f'<gml:posList srsDimension="3">{pos}</gml:posList>'
        "</gml:LinearRing></gml:exterior></gml:Polygon></gml:surfaceMember>"
    )


def _box_faces(dx: float, dy: float, dz: float) -> list[str]:
    """The six faces of the box (0, 0, 0)..(dx, dy, dz), each ring counter-clockwise seen from
    outside."""
    return [
        _polygon((0, 0, 0), (0, dy, 0), (dx, dy, 0), (dx, 0, 0)),  # floor, facing down
        _polygon((0, 0, dz), (dx, 0, dz), (dx, dy, dz), (0, dy, dz)),  # ceiling, facing up
        _polygon((0, 0, 0), (dx, 0, 0), (dx, 0, dz), (0, 0, dz)),  # south
        _polygon((dx, 0, 0), (dx, dy, 0), (dx, dy, dz), (dx, 0, dz)),  # east
        _polygon((dx, dy, 0), (0, dy, 0), (0, dy, dz), (dx, dy, dz)),  # north
        _polygon((0, dy, 0), (0, 0, 0), (0, 0, dz), (0, dy, dz)),  # west
    ]


def _citygml() -> str:
    solid = "".join(_box_faces(*ROOM))
    table = _polygon((1, 1, TABLE_Z), (2, 1, TABLE_Z), (2, 2, TABLE_Z), (1, 2, TABLE_Z))
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<core:CityModel xmlns:core="http://www.opengis.net/citygml/2.0"
  xmlns:bldg="http://www.opengis.net/citygml/building/2.0" xmlns:gml="http://www.opengis.net/gml">
 <core:cityObjectMember><bldg:Building gml:id="house">
  <bldg:interiorRoom><bldg:Room gml:id="room">
   <bldg:lod4Solid><gml:Solid srsName="EPSG:25832"><gml:exterior><gml:CompositeSurface>
    {solid}
   </gml:CompositeSurface></gml:exterior></gml:Solid></bldg:lod4Solid>
   <bldg:interiorFurniture><bldg:BuildingFurniture gml:id="table">
    <bldg:lod4Geometry><gml:MultiSurface>{table}</gml:MultiSurface></bldg:lod4Geometry>
   </bldg:BuildingFurniture></bldg:interiorFurniture>
  </bldg:Room></bldg:interiorRoom>
 </bldg:Building></core:cityObjectMember>
</core:CityModel>
"""


@pytest.fixture(scope="module")
def room_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("room_solid")
    src = folder / "room_solid.gml"
    src.write_text(_citygml())
    db = folder / "room_solid.sqlite"
    import_files([src], db, progress=False)
    return db


IN_ROOM = (X + 3.0, Y + 1.5, Z + 1.6)


def test_in_a_room_given_by_its_solid_its_polygons_are_selected(room_db: Path) -> None:
    with CityStore(room_db) as store:
        scene = store.select(IN_ROOM)
    assert (scene.case, scene.building_id, scene.room_id) == ("in_room", "house", "room")
    # The room's 6 solid faces and the table's top: 2 triangles each.
    assert sorted(zip(scene.object_ids, scene.object_classes, strict=True)) == [
        ("room", "Room"),
        ("table", "BuildingFurniture"),
    ]
    assert scene.polygon_count == 7
    assert scene.triangle_count == 14
    room_index = scene.object_ids.index("room")
    per_object = [0, 0]
    for batch in scene.batches:
        for i in batch.triangle_object_index.tolist():
            per_object[i] += 1
    assert per_object[room_index] == 12 and per_object[1 - room_index] == 2


def test_outside_the_room_solid_is_not_drawn_as_the_building_hull(room_db: Path) -> None:
    # Interior classes stay out of a hull: seen from outside, this building shows nothing.
    with CityStore(room_db) as store:
        scene = store.select((X + 10.0, Y + 1.5, Z + 1.6), radius_m=50.0)
    assert scene.case == "outside" and scene.buildings_in_radius == ["house"]
    assert scene.polygon_count == 0 and scene.object_ids == []


def test_select_command_counts_the_room_solid(room_db: Path) -> None:
    cityar = str(Path(sys.executable).parent / "cityar")
    done = subprocess.run(
        [cityar, "select", str(room_db), "--at", *map(str, IN_ROOM), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert (out["case"], out["room"], out["objects"], out["polygons"]) == ("in_room", "room", 2, 7)
