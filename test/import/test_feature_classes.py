"""Every CityGML feature class (bridges, tunnels, transportation, vegetation, city furniture,
water bodies, land use, relief, generic objects, groups) stored with its geometry, semantics and
attributes, in CityGML 2.0, 3.0 and CityJSON.

Per class, the database's objects, polygons and semantic surfaces (by the class of the feature
they bound) equal the counts cityar_testing.citygml_reference makes from the XML alone.
"""

from __future__ import annotations

import json
import sqlite3
from collections import Counter
from pathlib import Path

import pytest

from cityar_import.importer import import_files
from cityar_testing.citygml_reference import class_counts

DATA = Path(__file__).resolve().parents[2] / "data"
CITYGML_SAMPLES = [
    "citygml/all_feature_classes_v2.gml",
    "citygml3/all_feature_classes_v3.gml",
    "citygml/BridgeAndBuilding.gml",
    "citygml/lod4_building_v2.gml",
    "citygml/Building_and_garage_LOD2-EPSG25832.gml",
    "citygml3/Building_CityGML3.0_LOD2_with_several_attributes.gml",
]
_SEMANTIC_TABLES = ("boundary_surfaces", "openings", "traffic_areas", "water_surfaces")


def _import(src: Path, tmp_path: Path) -> sqlite3.Connection:
    db = tmp_path / f"{src.stem}.sqlite"
    import_files([src], db, progress=False)
    return sqlite3.connect(db)


def _database_counts(conn: sqlite3.Connection) -> tuple[Counter, Counter, Counter]:
    objects = Counter(dict(conn.execute("SELECT class, count(*) FROM objects GROUP BY class")))
    del objects["CityModel"]
    polygons = Counter(
        dict(
            conn.execute(
                "SELECT object_class, count(*) FROM geometries WHERE copy_of IS NULL GROUP BY 1"
            )
        )
    )
    polygons.update(
        dict(
            conn.execute(
                "SELECT o.class, count(*) FROM terrain_triangles t "
                "JOIN objects o ON o.id = t.relief_id GROUP BY 1"
            )
        )
    )
    semantic: Counter[tuple[str, str]] = Counter()
    for table in _SEMANTIC_TABLES:
        for parent_class, cls, n in conn.execute(
            f"SELECT p.class, s.class, count(*) FROM {table} s "
            "JOIN objects p ON p.id = s.parent_id GROUP BY 1, 2"
        ):
            semantic[(parent_class, cls)] += n
    return objects, polygons, semantic


@pytest.mark.parametrize("name", CITYGML_SAMPLES)
def test_per_class_counts_match_the_reference(name: str, tmp_path: Path) -> None:
    expected = class_counts(DATA / name)
    objects, polygons, semantic = _database_counts(_import(DATA / name, tmp_path))
    assert objects == expected.objects
    assert polygons == expected.polygons
    assert semantic == expected.semantic_surfaces


def test_every_new_feature_class_is_in_the_samples() -> None:
    """The two samples hold a bridge, tunnel, roads, vegetation, ... : the comparison above is
    not vacuous for any of them."""
    v2 = class_counts(DATA / "citygml/all_feature_classes_v2.gml")
    v3 = class_counts(DATA / "citygml3/all_feature_classes_v3.gml")
    for cls in ("Bridge", "BridgePart", "BridgeRoom", "Tunnel", "HollowSpace", "Road",
                "TrafficArea", "SolitaryVegetationObject", "PlantCover", "CityFurniture",
                "WaterBody", "WaterSurface", "LandUse", "CityObjectGroup"):  # fmt: skip
        assert v2.objects[cls] >= 1 and v3.objects[cls] >= 1, cls
        if cls != "CityObjectGroup":
            assert v2.polygons[cls] >= 1, cls
    # A 3.0 road's polygons are its sections' traffic areas.
    assert v3.polygons["TrafficArea"] == 1 and v3.polygons["Intersection"] == 1
    assert v2.objects["GenericCityObject"] == 2 and v3.objects["GenericOccupiedSpace"] == 1
    assert v3.objects["Section"] == 1 and v3.objects["Marking"] == 1
    assert v2.objects["MassPointRelief"] == 1 and v2.objects["BreaklineRelief"] == 1


@pytest.mark.parametrize(
    "name", ["citygml/all_feature_classes_v2.gml", "citygml3/all_feature_classes_v3.gml"]
)
def test_attributes_hierarchy_and_group_members(name: str, tmp_path: Path) -> None:
    conn = _import(DATA / name, tmp_path)
    bridge_id, function, movable = conn.execute(
        "SELECT id, function, is_movable FROM bridges WHERE gml_id = 'BR_1'"
    ).fetchone()
    assert (function, movable) == ("pedestrian", 0)
    # Everything below the bridge is the bridge's: selected and drawn with it.
    below = conn.execute(
        "SELECT DISTINCT building_id FROM geometries WHERE object_gml_id LIKE 'BR_1%'"
    ).fetchall()
    assert below == [(bridge_id,)]
    part = conn.execute("SELECT id, building_part_id FROM bridge_parts").fetchone()
    assert part[0] == part[1]
    room_id, room_of_furniture = conn.execute(
        "SELECT r.id, f.room_id FROM bridge_rooms r JOIN bridge_furniture f ON f.parent_id = r.id"
    ).fetchone()
    assert room_id == room_of_furniture
    species, height = conn.execute(
        "SELECT species, height_m FROM solitary_vegetation_objects"
    ).fetchone()
    assert (species, height) == ("Tilia cordata", 8.0)
    # The tree's template (a 1 m box, 4 m high) scaled by 2 and placed at its reference point.
    tree_box = conn.execute(
        "SELECT min_x, min_y, min_z, max_x, max_y, max_z FROM solitary_vegetation_objects"
    ).fetchone()
    assert tree_box == pytest.approx((500049, 5600019, 0, 500051, 5600021, 8))
    assert conn.execute("SELECT surface_material FROM traffic_areas WHERE class = 'TrafficArea'")\
        .fetchone() == ("asphalt",)  # fmt: skip
    assert conn.execute("SELECT water_level FROM water_surfaces WHERE class = 'WaterSurface'")\
        .fetchone() == ("average",)  # fmt: skip
    members = conn.execute(
        "SELECT m.member_gml_id, m.role FROM group_members m "
        "JOIN city_object_groups g ON g.id = m.group_id ORDER BY m.rowid"
    ).fetchall()
    assert members[:2] == [("BR_1", "over"), ("RD_1", "under")]


def test_cityjson_feature_classes(tmp_path: Path) -> None:
    src = DATA / "cityjson/all_feature_classes.city.json"
    conn = _import(src, tmp_path)
    objects, polygons, semantic = _database_counts(conn)
    doc = json.loads(src.read_text())
    renamed = {"TransportSquare": "Square", "TunnelHollowSpace": "HollowSpace"}
    expected_objects = Counter(
        renamed.get(o["type"], o["type"]) for o in doc["CityObjects"].values()
    )
    for cls, n in expected_objects.items():
        assert objects[cls] == n, cls
    assert semantic[("Road", "TrafficArea")] == 1 and semantic[("Road", "Marking")] == 1
    assert semantic[("WaterBody", "WaterSurface")] == 1
    assert polygons["AuxiliaryTrafficArea"] == 2 and polygons["BridgePart"] == 6
    assert conn.execute("SELECT surface_material FROM traffic_areas WHERE class = 'TrafficArea'")\
        .fetchone() == ("asphalt",)  # fmt: skip
    assert conn.execute("SELECT average_height_m FROM plant_covers").fetchone() == (0.5,)
    assert conn.execute("SELECT member_gml_id, role FROM group_members").fetchall() == [
        ("BR_1", "over"),
        ("RD_1", "under"),
    ]
