"""CityGML 3.0 import (citygml_reader.py with citygml3_names.py) through ``cityar import``.

The three OGC samples in data/citygml3 with their exact counts, written out here (by class; the
polygons by the class of the object holding them; what is skipped), read back with
``cityar info --json`` and SQL; one handwritten file with what the samples lack (openings in a
wall and in a room, a room, a constructive element with a window, a storey, appearance 3.0,
generic attributes 3.0) read back through the store; malformed 3.0 files.
"""

from __future__ import annotations

import contextlib
import io
import json
import sqlite3
from pathlib import Path

import pytest

from cityar_import.citygml_reader import CityGMLReader
from cityar_import.database_info import database_messages
from cityar_import.errors import CityGMLSyntaxError
from cityar_import.importer import import_files
from cityar_import.spatialite import connect_spatialite
from cityar_store.city_store import CityStore
from cityar_tracker.cli import main

DATA = Path(__file__).resolve().parents[2] / "data" / "citygml3"
LOD2 = "Building_CityGML3.0_LOD2_with_several_attributes.gml"
DYNAMIZER = "Building_CityGML3.0_with_Dynamizer_and_inline_Timeseries.gml"
LOCAL_CRS = "LocalCRS_CityGML3.gml"
HOUSE_SURFACES = {"RoofSurface": 2, "WallSurface": 8, "GroundSurface": 1}
LOCAL_CRS_SKIPPED = (
    "the local engineering CRS local-CRS-1: not applied (coordinates kept as they are; its "
    "anchor point is in the CityModel's attributes)"
)

# Per sample: `cityar info` counts, polygons by the class of their object, boundary surfaces by
# class, SRID, xlink:href geometry references, what is skipped.
SAMPLES: dict[str, dict[str, object]] = {
    LOD2: {
        "counts": {
            "CityModel": 1, "Building": 1, **HOUSE_SURFACES, "Address": 1, "Polygon": 11,
            "Triangle": 0,
        },
        "polygons": HOUSE_SURFACES,
        "surfaces": HOUSE_SURFACES,
        "srid": 31468,  # urn:adv:crs:DE_DHDN_3GK4*DE_DHHN92_NH
        "refs": 11,  # the Building's lod2Solid: its surfaces' polygons
        "skipped": {"multiPoint of Address": 1},
    },
    DYNAMIZER: {
        "counts": {
            "CityModel": 1, "Building": 1, **HOUSE_SURFACES, "Address": 1, "Polygon": 11,
            "Triangle": 0,
        },
        "polygons": HOUSE_SURFACES,
        "surfaces": HOUSE_SURFACES,
        "srid": 31468,
        "refs": 11,
        "skipped": {"dynamizer of RoofSurface": 1},
    },
    LOCAL_CRS: {
        "counts": {
            "CityModel": 1, "Building": 1, "Address": 1, "ReliefFeature": 1, "TINRelief": 1,
            "Polygon": 6, "Triangle": 9,
        },
        "polygons": {"Building": 6},  # the lod1Solid; the TIN's 9 triangles: terrain_triangles
        "surfaces": {},
        "srid": 0,  # a local engineering CRS: kept as it is
        "refs": 0,
        "skipped": {LOCAL_CRS_SKIPPED: 1, "multiPoint of Address": 1},
    },
}  # fmt: skip


def _import(src: Path, db: Path) -> int:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return main(["import", str(src), "--db", str(db), "--no-progress"])


def _info(db: Path, capsys: pytest.CaptureFixture[str]) -> dict[str, object]:
    assert main(["info", str(db), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def _skipped(db: Path) -> dict[str, int]:
    return {
        kind.removeprefix("skipped "): n
        for kind, n, _ in database_messages(db)
        if kind.startswith("skipped ")
    }


@pytest.fixture(scope="module")
def imported(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("citygml3")
    dbs = {}
    for name in SAMPLES:
        db = out / f"{Path(name).stem}.sqlite"
        assert _import(DATA / name, db) == 0
        dbs[name] = db
    return dbs


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_sample_counts(
    name: str, imported: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    want = SAMPLES[name]
    db = imported[name]
    info = _info(db, capsys)
    assert info["counts"] == want["counts"]
    assert info["srid"] == want["srid"]
    assert info["invalid_polygons"] == 0
    assert info["triangles"] > 0
    conn = sqlite3.connect(db)
    polygons = conn.execute(
        "SELECT object_class, count(*) FROM geometries WHERE copy_of IS NULL GROUP BY object_class"
    ).fetchall()
    assert dict(polygons) == want["polygons"]
    surfaces = conn.execute("SELECT class, count(*) FROM boundary_surfaces GROUP BY class")
    assert dict(surfaces.fetchall()) == want["surfaces"]
    assert conn.execute("SELECT count(*) FROM openings").fetchone() == (0,)
    refs = conn.execute("SELECT count(*), coalesce(sum(n_polygons != 1), 0) FROM geometry_refs")
    assert refs.fetchone() == (want["refs"], 0)  # every reference resolves to its polygon
    assert conn.execute(
        "SELECT count(*) FROM boundary_surfaces WHERE building_id IS NULL"
    ).fetchone() == (0,)
    assert _skipped(db) == want["skipped"]


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_version_is_recorded_as_citygml_3(name: str, imported: dict[str, Path]) -> None:
    conn = sqlite3.connect(imported[name])
    assert conn.execute("SELECT kind, citygml_version FROM source_files").fetchall() == [
        ("citygml", "3.0")
    ]
    versions = conn.execute("SELECT value FROM metadata WHERE key = 'citygml_versions'")
    assert json.loads(versions.fetchone()[0]) == ["3.0"]


@pytest.mark.parametrize("name", [LOD2, DYNAMIZER])
def test_building_attributes_and_address(name: str, imported: dict[str, Path]) -> None:
    conn = sqlite3.connect(imported[name])
    row = conn.execute(
        "SELECT gml_id, name, function, roof_type, measured_height_m, attributes FROM buildings"
    ).fetchone()
    assert row[:4] == ("DEBY_LOD2_5744682", "DEBY_LOD2_5744682", "31001_9998", "3100")
    attributes = json.loads(row[5])
    assert attributes["creationDate"] == ["2014-10-08T00:00:00"]
    # con:height (measured, lowest ground point to highest roof edge) is measuredHeight.
    assert row[4] == (8.55 if name == LOD2 else None)
    assert conn.execute(
        "SELECT country, locality, thoroughfare, house_number, postal_code, formatted, "
        "parent_gml_id FROM addresses"
    ).fetchall() == [
        (
            "Germany", "Moosach", "Am Hang", "15", "85665", "Am Hang 15, 85665 Moosach, Germany",
            "DEBY_LOD2_5744682",
        )
    ]  # fmt: skip
    generic = [json.loads(g) for (g,) in conn.execute("SELECT generic_attributes FROM buildings")]
    surface_generic = conn.execute(
        "SELECT gml_id, generic_attributes FROM boundary_surfaces WHERE generic_attributes != '{}'"
    ).fetchall()
    if name == LOD2:
        assert generic == [{"StandLK": "2014-07-28", "Gemeindeschluessel": "09175128"}]
        assert surface_generic == []
    else:  # the RoofSurface's DoubleAttribute; its Dynamizer (time series) is skipped
        assert generic == [{}]
        assert surface_generic == [
            ("DEBY_LOD2_5744682_roofsurface1", '{"diffuse_irradiation": 1454.63}')
        ]


def test_local_engineering_crs_is_kept_local_with_srid_0(imported: dict[str, Path]) -> None:
    db = imported[LOCAL_CRS]
    conn = sqlite3.connect(db)
    warnings = [kind for kind, _, _ in database_messages(db) if "CRS" in kind]
    assert warnings == [
        "skipped " + LOCAL_CRS_SKIPPED,
        "unknown CRS '#local-CRS-1': kept verbatim, SRID 0 (taken as a local CRS in metres: "
        "GNSS positions cannot be placed in this model)",
    ]
    (attributes,) = conn.execute("SELECT attributes FROM city_models").fetchone()
    assert json.loads(attributes)["engineeringCRS"] == [
        {
            "gml_id": "local-CRS-1",
            "identifier": "urn:ogc:def:crs:local:CRS:1",
            "anchorDefinition": "458868.0 5438343.0 112.0",
            "anchorCRS": "urn:ogc:def:crs,crs:EPSG::25832,crs:EPSG::5783",
        }
    ]
    bbox = conn.execute("SELECT value FROM metadata WHERE key = 'bbox'").fetchone()[0]
    assert json.loads(bbox) == [0.0, 0.0, 0.0, 24.0, 19.0, 4.0]  # the local coordinates
    assert conn.execute("SELECT count(*) FROM terrain_triangles").fetchone() == (9,)
    assert conn.execute(
        "SELECT function, roof_type, measured_height_m, year_of_construction, "
        "storeys_above_ground, storey_heights_above_ground_m FROM buildings"
    ).fetchone() == ("1000", "1030", 5.0, 1985, 1, "3.0")


# -- a handwritten 3.0 file: what the samples do not show -----------------------------------------

X, Y = 458800.0, 5438300.0


def _ring(pts: list[tuple[float, float, float]]) -> str:
    return " ".join(f"{X + x} {Y + y} {z}" for x, y, z in pts)


def _polygon(gml_id: str | None, outer: list, *holes: list) -> str:
    pid, outer_id, hole_id = (
        (f' gml:id="{gml_id}"', f' gml:id="{gml_id}-outer"', f' gml:id="{gml_id}-hole"')
        if gml_id
        else ("", "", "")
    )
    inner = "".join(
        f"<gml:interior><gml:LinearRing{hole_id}><gml:posList>{_ring(h)}"
        "</gml:posList></gml:LinearRing></gml:interior>"
        for h in holes
    )
    return (
        f"<gml:Polygon{pid}><gml:exterior><gml:LinearRing{outer_id}>\n"
        f'<gml:posList srsDimension="3">{_ring(outer)}</gml:posList>\n'
        f"</gml:LinearRing></gml:exterior>{inner}</gml:Polygon>"
    )


def _multi(lod: int, *polygons: str) -> str:
    members = "".join(f"<gml:surfaceMember>{p}</gml:surfaceMember>" for p in polygons)
    return (
        f"<core:lod{lod}MultiSurface><gml:MultiSurface>{members}</gml:MultiSurface>"
        f"</core:lod{lod}MultiSurface>"
    )


WALL = [(0, 0, 100), (10, 0, 100), (10, 0, 103), (0, 0, 103), (0, 0, 100)]
DOOR = [(4, 0, 100.2), (5, 0, 100.2), (5, 0, 102.2), (4, 0, 102.2), (4, 0, 100.2)]
GROUND = [(0, 0, 100), (0, 8, 100), (10, 8, 100), (10, 0, 100), (0, 0, 100)]
INNER_WALL = [(0.3, 0.3, 100), (9.7, 0.3, 100), (9.7, 0.3, 103), (0.3, 0.3, 103), (0.3, 0.3, 100)]
FLOOR = [(0.3, 0.3, 100), (9.7, 0.3, 100), (9.7, 7.7, 100), (0.3, 7.7, 100), (0.3, 0.3, 100)]
SLAB = [(0, 0, 103), (10, 0, 103), (10, 8, 103), (0, 8, 103), (0, 0, 103)]
SKYLIGHT = [(2, 2, 103.1), (3, 2, 103.1), (3, 3, 103.1), (2, 3, 103.1), (2, 2, 103.1)]
BENCH = [(8, 6, 100.5), (9, 6, 100.5), (9, 7, 100.5), (8, 7, 100.5), (8, 6, 100.5)]
SMALL_FLOOR = [(0.3, 5, 100), (3, 5, 100), (3, 7.7, 100), (0.3, 7.7, 100), (0.3, 5, 100)]
PART_ROOF = [(10, 0, 103), (14, 0, 103), (14, 8, 103), (10, 8, 103), (10, 0, 103)]
# An implicit geometry's template, relative to its reference point (X + 1, Y + 1, 103).
CHIMNEY = [(-X, -Y, 0), (-X + 0.5, -Y, 0), (-X + 0.5, -Y, 1), (-X, -Y, 1), (-X, -Y, 0)]

HEAD = f"""<?xml version="1.0" encoding="UTF-8"?>
<core:CityModel xmlns:core="http://www.opengis.net/citygml/3.0"
 xmlns:bldg="http://www.opengis.net/citygml/building/3.0"
 xmlns:con="http://www.opengis.net/citygml/construction/3.0"
 xmlns:gen="http://www.opengis.net/citygml/generics/3.0"
 xmlns:app="http://www.opengis.net/citygml/appearance/3.0"
 xmlns:vers="http://www.opengis.net/citygml/versioning/3.0"
 xmlns:gml="http://www.opengis.net/gml/3.2" xmlns:xlink="http://www.w3.org/1999/xlink"
 gml:id="model">
 <gml:name>Handwritten CityGML 3.0 house</gml:name>
 <gml:boundedBy><gml:Envelope srsName="EPSG:25832" srsDimension="3">
  <gml:lowerCorner>{X} {Y} 100</gml:lowerCorner>
  <gml:upperCorner>{X + 14} {Y + 8} 103.1</gml:upperCorner>
 </gml:Envelope></gml:boundedBy>
"""


def _generic(kind: str, name: str, value: str) -> str:
    return (
        f"<core:genericAttribute><gen:{kind}><gen:name>{name}</gen:name>{value}</gen:{kind}>"
        "</core:genericAttribute>"
    )


HOUSE = (
    HEAD
    + f"""<core:cityObjectMember><bldg:Building gml:id="B">
 <gml:name>House</gml:name>
 {_generic("StringAttribute", "owner", "<gen:value>city</gen:value>")}
 {_generic("IntAttribute", "rooms", "<gen:value>2</gen:value>")}
 {_generic("MeasureAttribute", "area", '<gen:value uom="m2">80.5</gen:value>')}
 {_generic("GenericAttributeSet", "survey", _generic("DoubleAttribute", "accuracy", "<gen:value>0.25</gen:value>"))}
 <core:appearance><app:Appearance><app:theme>rgb</app:theme>
  <app:surfaceData><app:X3DMaterial gml:id="red"><app:diffuseColor>1 0 0</app:diffuseColor>
   <app:target>#door-poly</app:target></app:X3DMaterial></app:surfaceData>
  <app:surfaceData><app:ParameterizedTexture gml:id="bricks"><app:imageURI>bricks.png</app:imageURI>
   <app:textureParameterization><app:TextureAssociation><app:target>#wall-poly</app:target>
    <app:textureParameterization><app:TexCoordList>
     <app:textureCoordinates>0 0 1 0 1 1 0 1 0 0</app:textureCoordinates>
     <app:textureCoordinates>0.4 0.1 0.4 0.7 0.5 0.7 0.5 0.1 0.4 0.1</app:textureCoordinates>
     <app:ring>#wall-poly-outer</app:ring><app:ring>#wall-poly-hole</app:ring>
    </app:TexCoordList></app:textureParameterization>
   </app:TextureAssociation></app:textureParameterization>
  </app:ParameterizedTexture></app:surfaceData>
 </app:Appearance></core:appearance>
 <core:boundary><con:WallSurface gml:id="W">
  {_multi(3, _polygon("wall-poly", WALL, DOOR[::-1]))}
  <con:fillingSurface><con:DoorSurface gml:id="D-ext"><gml:name>Front door</gml:name>
   {_multi(3, _polygon("door-poly", DOOR))}
  </con:DoorSurface></con:fillingSurface>
 </con:WallSurface></core:boundary>
 <core:boundary><con:GroundSurface gml:id="G">{_multi(3, _polygon(None, GROUND))}</con:GroundSurface></core:boundary>
 <core:lod3Solid><gml:Solid><gml:exterior><gml:Shell>
  <gml:surfaceMember xlink:href="#wall-poly"/><gml:surfaceMember xlink:href="#door-poly"/>
 </gml:Shell></gml:exterior></gml:Solid></core:lod3Solid>
 <con:dateOfConstruction>1999-05-01</con:dateOfConstruction>
 <con:height><con:Height><con:highReference>highestRoofEdge</con:highReference>
  <con:lowReference>lowestGroundPoint</con:lowReference><con:status>measured</con:status>
  <con:value uom="m">3.0</con:value></con:Height></con:height>
 <bldg:function>1010</bldg:function>
 <bldg:storeysAboveGround>1</bldg:storeysAboveGround>
 <bldg:buildingConstructiveElement><bldg:BuildingConstructiveElement gml:id="CE">
  <bldg:class>slab</bldg:class>
  {_multi(3, _polygon(None, SLAB))}
  <con:filling><con:Window gml:id="WIN">
   <core:boundary><con:WindowSurface gml:id="WIN-s">{_multi(3, _polygon("sky-poly", SKYLIGHT))}</con:WindowSurface></core:boundary>
  </con:Window></con:filling>
 </bldg:BuildingConstructiveElement></bldg:buildingConstructiveElement>
 <bldg:buildingRoom><bldg:BuildingRoom gml:id="R1"><gml:name>Hall</gml:name>
  <bldg:usage>1000</bldg:usage>
  <core:boundary><con:InteriorWallSurface gml:id="IW">
   {_multi(3, _polygon(None, INNER_WALL, [(x, 0.3, z) for x, _, z in DOOR[::-1]]))}
   <con:fillingSurface><con:DoorSurface gml:id="D-int"><core:lod3MultiSurface><gml:MultiSurface>
    <gml:surfaceMember><gml:OrientableSurface orientation="-">
     <gml:baseSurface xlink:href="#door-poly"/></gml:OrientableSurface></gml:surfaceMember>
   </gml:MultiSurface></core:lod3MultiSurface></con:DoorSurface></con:fillingSurface>
  </con:InteriorWallSurface></core:boundary>
  <core:boundary><con:FloorSurface gml:id="F">{_multi(3, _polygon(None, FLOOR))}</con:FloorSurface></core:boundary>
  <bldg:buildingFurniture><bldg:BuildingFurniture gml:id="bench">
   {_multi(2, _polygon(None, BENCH))}</bldg:BuildingFurniture></bldg:buildingFurniture>
 </bldg:BuildingRoom></bldg:buildingRoom>
 <bldg:buildingSubdivision><bldg:Storey gml:id="S0"><gml:name>Ground floor</gml:name>
  {_multi(0, _polygon(None, GROUND))}
  <bldg:buildingRoom xlink:href="#R1"/>
  <bldg:buildingRoom><bldg:BuildingRoom gml:id="R2">
   <core:boundary><con:FloorSurface gml:id="F2">{_multi(3, _polygon(None, SMALL_FLOOR))}</con:FloorSurface></core:boundary>
  </bldg:BuildingRoom></bldg:buildingRoom>
 </bldg:Storey></bldg:buildingSubdivision>
 <bldg:buildingInstallation><bldg:BuildingInstallation gml:id="chimney">
  <core:lod2ImplicitRepresentation><core:ImplicitGeometry>
   <core:transformationMatrix>1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1</core:transformationMatrix>
   <core:referencePoint><gml:Point><gml:pos>{X + 1} {Y + 1} 103</gml:pos></gml:Point></core:referencePoint>
   <core:relativeGeometry>{_polygon(None, CHIMNEY)}</core:relativeGeometry>
  </core:ImplicitGeometry></core:lod2ImplicitRepresentation>
 </bldg:BuildingInstallation></bldg:buildingInstallation>
 <bldg:buildingPart><bldg:BuildingPart gml:id="P">
  <core:boundary><con:RoofSurface gml:id="PR">{_multi(2, _polygon(None, PART_ROOF))}</con:RoofSurface></core:boundary>
 </bldg:BuildingPart></bldg:buildingPart>
</bldg:Building></core:cityObjectMember>
<core:versionMember><vers:Version gml:id="v1"/></core:versionMember>
</core:CityModel>
"""
)

HOUSE_COUNTS = {
    "CityModel": 1, "Building": 1, "BuildingPart": 1, "Room": 2, "BuildingFurniture": 1,
    "BuildingConstructiveElement": 1, "BuildingInstallation": 1, "WallSurface": 1,
    "GroundSurface": 1, "InteriorWallSurface": 1, "FloorSurface": 2, "RoofSurface": 1, "Door": 2,
    "Window": 1, "X3DMaterial": 1, "ParameterizedTexture": 1, "Polygon": 11, "Triangle": 0,
}  # fmt: skip
HOUSE_SKIPPED = {
    "Storey (not stored; its stored children kept on its parent)": 1,
    "lod0MultiSurface of Storey": 1,
    "xlink feature reference in buildingRoom": 1,
    "WindowSurface of Window (its polygons kept on the Window)": 1,
    "Version": 1,
}


@pytest.fixture(scope="module")
def house(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("house3")
    src = out / "house.gml"
    src.write_text(HOUSE, encoding="utf-8")
    db = out / "house.sqlite"
    assert _import(src, db) == 0
    return db


def test_house_counts(house: Path, capsys: pytest.CaptureFixture[str]) -> None:
    info = _info(house, capsys)
    assert info["counts"] == HOUSE_COUNTS
    assert info["srid"] == 25832 and info["invalid_polygons"] == 0
    assert _skipped(house) == HOUSE_SKIPPED


def test_house_doors_with_their_wall_and_room(house: Path) -> None:
    """The DoorSurface in the wall, and the room's DoorSurface in its InteriorWallSurface (an
    xlink to the front door's polygon, reversed), are the store's doors."""
    conn = sqlite3.connect(house)
    assert conn.execute(
        "SELECT o.gml_id, o.class, o.parent_gml_id, o.name FROM openings o ORDER BY o.id"
    ).fetchall() == [
        ("D-ext", "Door", "W", "Front door"),
        ("WIN", "Window", "CE", None),  # its WindowSurface's polygon is the Window's
        ("D-int", "Door", "IW", None),
    ]
    assert conn.execute(
        "SELECT g.gml_id, g.reversed, s.gml_id FROM geometries g JOIN openings o "
        "ON o.id = g.object_id LEFT JOIN geometries s ON s.id = g.copy_of ORDER BY g.id"
    ).fetchall() == [("door-poly", 0, None), ("sky-poly", 0, None), (None, 1, "door-poly")]
    with CityStore(house) as store:
        doors = {d.gml_id: d for d in store.doors()}
        assert sorted(doors) == ["D-ext", "D-int"]
        assert (doors["D-ext"].building_id, doors["D-ext"].room_id) == ("B", None)
        assert (doors["D-int"].building_id, doors["D-int"].room_id) == ("B", "R1")
        assert doors["D-ext"].name == "Front door"
        for door in doors.values():  # 1 m × 2 m in the wall's plane y = 0
            corners = door.corners.corners_map_m + store.origin_model_m
            assert corners[:, 1] == pytest.approx([Y] * 4)
            assert corners[:, 0].min() == pytest.approx(X + 4)
            assert corners[:, 0].max() == pytest.approx(X + 5)
            assert corners[:, 2].max() - corners[:, 2].min() == pytest.approx(2.0)
        assert [d.gml_id for d in store.doors(("Door", "Window"))] == ["D-ext", "WIN", "D-int"]


def test_house_rooms_parts_and_elements(house: Path) -> None:
    conn = sqlite3.connect(house)
    rooms = conn.execute(
        "SELECT r.gml_id, r.name, r.usage, r.parent_gml_id, r.room_id = r.id FROM rooms r "
        "ORDER BY r.id"
    ).fetchall()
    # R2 sat in the Storey (not stored): it hangs on the Building.
    assert rooms == [("R1", "Hall", "1000", "B", 1), ("R2", None, None, "B", 1)]
    room_of = dict(conn.execute("SELECT id, gml_id FROM rooms").fetchall())
    in_rooms = conn.execute(
        "SELECT gml_id, room_id FROM boundary_surfaces WHERE room_id IS NOT NULL UNION ALL "
        "SELECT gml_id, room_id FROM building_furniture UNION ALL "
        "SELECT gml_id, room_id FROM openings WHERE room_id IS NOT NULL ORDER BY 1"
    ).fetchall()
    assert [(g, room_of[r]) for g, r in in_rooms] == [
        ("D-int", "R1"), ("F", "R1"), ("F2", "R2"), ("IW", "R1"), ("bench", "R1")
    ]  # fmt: skip
    assert conn.execute(
        "SELECT gml_id, class, parent_gml_id, class_code FROM building_installations ORDER BY id"
    ).fetchall() == [
        ("CE", "BuildingConstructiveElement", "B", "slab"),
        ("chimney", "BuildingInstallation", "B", None),
    ]
    # The chimney: its ImplicitGeometry's template (core:relativeGeometry) at its reference point.
    chimney = (
        connect_spatialite(house, read_only=True)
        .execute(
            "SELECT lod, property, MbrMinX(geom), MbrMinY(geom), MbrMaxX(geom), ST_MinZ(geom), "
            "ST_MaxZ(geom) FROM geometries WHERE object_gml_id = 'chimney'"
        )
        .fetchall()
    )
    assert chimney == [
        (2, "lod2ImplicitRepresentation", X + 1, Y + 1, X + 1.5, pytest.approx(103), 104)
    ]
    assert conn.execute(
        "SELECT p.gml_id, p.parent_gml_id, p.building_part_id = p.id FROM building_parts p"
    ).fetchall() == [("P", "B", 1)]
    assert conn.execute(
        "SELECT count(*) FROM geometries WHERE object_gml_id = 'PR' AND building_part_id IS NULL"
    ).fetchone() == (0,)


def test_house_attributes(house: Path) -> None:
    conn = sqlite3.connect(house)
    row = conn.execute(
        "SELECT function, measured_height_m, year_of_construction, storeys_above_ground, "
        "generic_attributes FROM buildings"
    ).fetchone()
    assert row[:4] == ("1010", 3.0, 1999, 1)
    assert json.loads(row[4]) == {
        "owner": "city",
        "rooms": 2,
        "area": {"value": 80.5, "uom": "m2"},
        "survey/accuracy": 0.25,
    }


def test_house_appearance(house: Path) -> None:
    conn = sqlite3.connect(house)
    appearances = conn.execute(
        "SELECT id, gml_id, class, theme, diffuse_r, image_uri FROM appearances ORDER BY id"
    ).fetchall()
    assert [a[1:] for a in appearances] == [
        ("red", "X3DMaterial", "rgb", 1.0, None),
        ("bricks", "ParameterizedTexture", "rgb", None, "bricks.png"),
    ]
    red, bricks = (a[0] for a in appearances)
    targets = conn.execute(
        "SELECT appearance_id, target_gml_id, ring_gml_id, length(tex_coords) "
        "FROM appearance_targets ORDER BY rowid"
    ).fetchall()
    assert targets == [
        (red, "door-poly", None, None),
        (bricks, "wall-poly", "wall-poly-outer", 5 * 2 * 4),
        (bricks, "wall-poly", "wall-poly-hole", 5 * 2 * 4),
    ]
    looks = conn.execute(
        "SELECT coalesce(gml_id, 'copy of ' || copy_of), material_id, texture_id FROM geometries "
        "WHERE material_id IS NOT NULL OR texture_id IS NOT NULL ORDER BY id"
    ).fetchall()
    door_id = conn.execute("SELECT id FROM geometries WHERE gml_id = 'door-poly'").fetchone()[0]
    assert looks == [
        ("wall-poly", None, bricks),
        ("door-poly", red, None),
        (f"copy of {door_id}", red, None),
    ]


def test_reader_keeps_the_tree_bounded(tmp_path: Path) -> None:
    """The 3.0 members are cleared as the 1.0/2.0 ones are: while one is read, of those before
    it only the last is left, emptied; what lxml has parsed ahead is one read's worth (constant
    memory, whatever the file's length)."""
    start, end = HOUSE.index("<core:cityObjectMember>"), HOUSE.index("<core:versionMember>")
    building = HOUSE[start:end]
    members = "".join(
        building.replace('gml:id="', f'gml:id="n{k}-').replace("#", f"#n{k}-") for k in range(300)
    )
    src = tmp_path / "many.gml"
    src.write_text(HEAD + members + "</core:CityModel>\n", encoding="utf-8")
    reader = CityGMLReader(src)
    seen: list[tuple[int, int, int]] = []  # (position, children of the one before, members)
    member = reader._member

    def watch(el):  # type: ignore[no-untyped-def]
        before = el.getprevious()
        parent = el.getparent()
        seen.append((parent.index(el), 0 if before is None else len(before), len(parent)))
        return member(el)

    reader._member = watch  # type: ignore[method-assign]
    n = sum(len(batch.objects) for batch in reader)
    assert n == 1 + 300 * 16  # the CityModel, and each house's 16 objects
    assert len(seen) == 300
    assert {(position, left) for position, left, _ in seen[1:]} == {(1, 0)}
    assert max(size for _, _, size in seen) < 15  # of 300


# -- malformed 3.0 files ------------------------------------------------------------------------


def _line_of(text: str, needle: str) -> int:
    return text[: text.index(needle)].count("\n") + 1


def test_truncated_file_is_an_error_with_line_and_no_database(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "truncated.gml"
    src.write_text(HOUSE[: len(HOUSE) // 2], encoding="utf-8")
    db = tmp_path / "city.sqlite"
    assert main(["import", str(src), "--db", str(db), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    line, col, _ = err.splitlines()[0].removeprefix(f"cityar import: {src}:").split(":", 2)
    assert line.isdigit() and col.isdigit()
    assert not db.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["truncated.gml"]


BAD_RING = f"{X + 10} {Y} 103 {X + 10} {Y} 103 {X + 10}"  # 7 numbers: not 3D points
BAD_WORD = f"{X + 14} {Y} 103 {X + 14} north 103"


@pytest.mark.parametrize(
    ("bad", "reason"),
    [
        (BAD_WORD, "could not convert string to float: 'north'"),
        (BAD_RING, "7 numbers do not form points of dimension 3"),
    ],
)
@pytest.mark.parametrize("worker", [False, True])
def test_unreadable_pos_list_is_an_error_with_line_and_no_database(
    tmp_path: Path, bad: str, reason: str, worker: bool
) -> None:
    """A CityGML 3.0 ring whose gml:posList is not numbers in whole 3D points stops the import
    with the file and the posList's line, in the worker process too; no database is left."""
    good = _ring(PART_ROOF)
    text = HOUSE.replace(good, bad, 1)
    src = tmp_path / "bad.gml"
    src.write_text(text, encoding="utf-8")
    db = tmp_path / "city.sqlite"
    with pytest.raises(CityGMLSyntaxError) as caught:
        import_files([src], db, progress=False, worker=worker)
    assert str(caught.value) == (
        f"{src}:{_line_of(text, bad)}: unreadable coordinates in gml:Polygon (no gml:id): {reason}"
    )
    assert not db.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.gml"]


def test_unreadable_pos_list_on_the_command_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = HOUSE.replace(_ring(DOOR), BAD_WORD, 1)
    src = tmp_path / "bad.gml"
    src.write_text(text, encoding="utf-8")
    db = tmp_path / "city.sqlite"
    assert main(["import", str(src), "--db", str(db), "--no-progress"]) == 1
    first = capsys.readouterr().err.splitlines()[0]
    assert first == (
        f"cityar import: {src}:{_line_of(text, BAD_WORD)}: unreadable coordinates in gml:Polygon "
        "'door-poly': could not convert string to float: 'north'"
    )
    assert not db.exists()


def test_a_citygml_2_pos_list_stays_an_invalid_polygon(tmp_path: Path) -> None:
    """CityGML 1.0/2.0 import as before: the same ring there is an invalid polygon, counted."""
    text = (
        HOUSE.replace("citygml/3.0", "citygml/2.0")
        .replace("building/3.0", "building/2.0")
        .replace("gml/3.2", "gml")
    )
    text = text[: text.index("<core:cityObjectMember>")] + (
        '<core:cityObjectMember><bldg:Building gml:id="B"><bldg:boundedBy>'
        '<bldg:WallSurface gml:id="W"><bldg:lod2MultiSurface><gml:MultiSurface>'
        f"<gml:surfaceMember>{_polygon('p', DOOR).replace(_ring(DOOR), BAD_WORD)}"
        "</gml:surfaceMember></gml:MultiSurface></bldg:lod2MultiSurface></bldg:WallSurface>"
        "</bldg:boundedBy></bldg:Building></core:cityObjectMember></core:CityModel>\n"
    )
    src = tmp_path / "v2.gml"
    src.write_text(text, encoding="utf-8")
    db = tmp_path / "city.sqlite"
    summary = import_files([src], db, progress=False)
    assert summary.files[0].version == "2.0"
    conn = sqlite3.connect(db)
    assert conn.execute("SELECT gml_id, valid, invalid_reason FROM geometries").fetchall() == [
        ("p", 0, "unreadable coordinates: could not convert string to float: 'north'")
    ]
