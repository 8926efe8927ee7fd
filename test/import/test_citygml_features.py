"""The parts of the standard the sample files do not all show, on one small handwritten file."""

from __future__ import annotations

import hashlib
import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from cityar_import.database_info import database_info
from cityar_import.importer import import_files
from cityar_import.spatialite import connect_spatialite
from cityar_import.srs import horizontal_epsg

NS = (
    'xmlns:core="http://www.opengis.net/citygml/1.0" '
    'xmlns:bldg="http://www.opengis.net/citygml/building/1.0" '
    'xmlns:gen="http://www.opengis.net/citygml/generics/1.0" '
    'xmlns:app="http://www.opengis.net/citygml/appearance/1.0" '
    'xmlns:gml="http://www.opengis.net/gml" xmlns:xlink="http://www.w3.org/1999/xlink"'
)
X, Y = 280100.0, 5657100.0


def _pos_list(pts: list[tuple[float, float, float]]) -> str:
    return " ".join(f"{X + x} {Y + y} {z}" for x, y, z in pts)


FLOOR = [(0, 0, 50), (10, 0, 50), (10, 10, 50), (0, 10, 50), (0, 0, 50)]
ROOF = [(0, 0, 60), (10, 0, 60), (10, 10, 60), (0, 10, 60), (0, 0, 60)]
WALL = [(0, 0, 50), (0, 0, 60), (10, 0, 60), (10, 0, 50)]

DOC = f"""<?xml version="1.0" encoding="UTF-8"?>
<core:CityModel {NS}>
 <gml:boundedBy><gml:Envelope srsName="urn:adv:crs:ETRS89_UTM32*DE_DHHN92_NH">
  <gml:lowerCorner>{X} {Y} 50</gml:lowerCorner><gml:upperCorner>{X + 10} {Y + 10} 60</gml:upperCorner>
 </gml:Envelope></gml:boundedBy>
 <core:cityObjectMember><bldg:Building gml:id="B">
  <gml:name>Test house</gml:name>
  <gen:stringAttribute name="owner"><gen:value>city</gen:value></gen:stringAttribute>
  <gen:intAttribute name="rooms"><gen:value>7</gen:value></gen:intAttribute>
  <gen:measureAttribute name="area"><gen:value uom="m2">99.5</gen:value></gen:measureAttribute>
  <gen:genericAttributeSet name="survey">
   <gen:doubleAttribute name="accuracy"><gen:value>0.25</gen:value></gen:doubleAttribute>
  </gen:genericAttributeSet>
  <bldg:function>1000</bldg:function><bldg:function>2000</bldg:function>
  <bldg:yearOfConstruction>1999</bldg:yearOfConstruction>
  <bldg:measuredHeight uom="m">10.0</bldg:measuredHeight>
  <bldg:storeysAboveGround>3</bldg:storeysAboveGround>
  <bldg:lod2Solid><gml:Solid gml:id="solid"><gml:exterior><gml:CompositeSurface>
   <gml:surfaceMember xlink:href="#roof-poly"/>
   <gml:surfaceMember xlink:href="#floor-poly"/>
  </gml:CompositeSurface></gml:exterior></gml:Solid></bldg:lod2Solid>
  <bldg:outerBuildingInstallation><bldg:BuildingInstallation gml:id="chimney">
   <bldg:lod2Geometry><gml:Triangle gml:id="chimney-tri"><gml:exterior><gml:LinearRing>
    <gml:posList>{_pos_list([(1, 1, 60), (2, 1, 60), (1, 2, 61), (1, 1, 60)])}</gml:posList>
   </gml:LinearRing></gml:exterior></gml:Triangle></bldg:lod2Geometry>
  </bldg:BuildingInstallation></bldg:outerBuildingInstallation>
  <bldg:interiorBuildingInstallation><bldg:IntBuildingInstallation gml:id="stairs"/>
  </bldg:interiorBuildingInstallation>
  <bldg:boundedBy><bldg:GroundSurface gml:id="ground"><bldg:lod2MultiSurface><gml:MultiSurface>
   <gml:surfaceMember><gml:OrientableSurface orientation="-"><gml:baseSurface>
    <gml:Polygon gml:id="floor-poly"><gml:exterior><gml:LinearRing>
     {"".join(f"<gml:pos>{X + x} {Y + y} {z}</gml:pos>" for x, y, z in FLOOR)}
    </gml:LinearRing></gml:exterior></gml:Polygon>
   </gml:baseSurface></gml:OrientableSurface></gml:surfaceMember>
  </gml:MultiSurface></bldg:lod2MultiSurface></bldg:GroundSurface></bldg:boundedBy>
  <bldg:boundedBy><bldg:WallSurface gml:id="wall"><bldg:lod2MultiSurface><gml:MultiSurface>
   <gml:surfaceMember><gml:Polygon gml:id="wall-poly"><gml:exterior><gml:LinearRing>
    <gml:coordinates>{" ".join(f"{X + x},{Y + y},{z}" for x, y, z in WALL)}</gml:coordinates>
   </gml:LinearRing></gml:exterior></gml:Polygon></gml:surfaceMember>
  </gml:MultiSurface></bldg:lod2MultiSurface></bldg:WallSurface></bldg:boundedBy>
  <bldg:boundedBy><bldg:RoofSurface gml:id="roof"><bldg:lod2MultiSurface>
   <gml:MultiSurface gml:id="roof-ms">
   <gml:surfaceMember><gml:Polygon gml:id="roof-poly"><gml:exterior><gml:LinearRing>
    <gml:posList srsDimension="3">{_pos_list(ROOF)}</gml:posList>
   </gml:LinearRing></gml:exterior><gml:interior><gml:LinearRing>
    <gml:posList>{_pos_list([(4, 4, 60), (4, 6, 60), (6, 6, 60), (6, 4, 60), (4, 4, 60)])}</gml:posList>
   </gml:LinearRing></gml:interior></gml:Polygon></gml:surfaceMember>
  </gml:MultiSurface></bldg:lod2MultiSurface></bldg:RoofSurface></bldg:boundedBy>
 </bldg:Building></core:cityObjectMember>
 <core:cityObjectMember><bldg:Building gml:id="B2">
  <bldg:interiorRoom><bldg:Room gml:id="R">
   <bldg:interiorFurniture><bldg:BuildingFurniture gml:id="table">
    <bldg:lod4ImplicitRepresentation><core:ImplicitGeometry>
     <core:transformationMatrix>2 0 0 0  0 2 0 0  0 0 2 0  0 0 0 1</core:transformationMatrix>
     <core:relativeGMLGeometry><gml:MultiSurface gml:id="table-template"><gml:surfaceMember>
      <gml:Polygon><gml:exterior><gml:LinearRing>
       <gml:posList srsDimension="2">0 0 1 0 1 1 0 1 0 0</gml:posList>
      </gml:LinearRing></gml:exterior></gml:Polygon>
     </gml:surfaceMember></gml:MultiSurface></core:relativeGMLGeometry>
     <core:referencePoint><gml:Point><gml:pos>{X + 3} {Y + 3} 51</gml:pos></gml:Point></core:referencePoint>
    </core:ImplicitGeometry></bldg:lod4ImplicitRepresentation>
   </bldg:BuildingFurniture></bldg:interiorFurniture>
  </bldg:Room></bldg:interiorRoom>
 </bldg:Building></core:cityObjectMember>
 <app:appearanceMember><app:Appearance><app:theme>summer</app:theme>
  <app:surfaceDataMember><app:X3DMaterial gml:id="red">
   <app:diffuseColor>0.8 0.1 0.1</app:diffuseColor><app:transparency>0.25</app:transparency>
   <app:shininess>0.5</app:shininess><app:target>#wall-poly</app:target>
   <app:target>#roof-ms</app:target>
  </app:X3DMaterial></app:surfaceDataMember>
  <app:surfaceDataMember><app:ParameterizedTexture gml:id="tex">
   <app:imageURI>tex/wall.jpg</app:imageURI><app:mimeType>image/jpeg</app:mimeType>
   <app:target uri="#wall-poly"><app:TexCoordList>
    <app:textureCoordinates ring="#wall-ring">0 0 0 1 1 1 1 0 0 0</app:textureCoordinates>
   </app:TexCoordList></app:target>
  </app:ParameterizedTexture></app:surfaceDataMember>
 </app:Appearance></app:appearanceMember>
</core:CityModel>
"""


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("features")
    src = folder / "house.gml"
    src.write_text(DOC)
    terrain = folder / "dtm.xyz"
    terrain.write_text(f"E N H\n{X} {Y} 49.5\n{X + 10},{Y},49.75\n# comment\n\n{X} {Y + 10} 50\n")
    out = folder / "house.sqlite"
    import_files([src], out, terrain=[terrain], progress=False)
    return out


def test_counts_srid_and_origin(db: Path) -> None:
    info = database_info(db)
    counts = info["counts"]
    assert counts["Building"] == 2 and counts["Room"] == 1 and counts["BuildingFurniture"] == 1
    assert counts["BuildingInstallation"] == 1 and counts["IntBuildingInstallation"] == 1
    assert counts["Polygon"] == 4 and counts["Triangle"] == 1 and counts["X3DMaterial"] == 1
    assert counts["ParameterizedTexture"] == 1
    assert info["srid"] == 25832
    assert info["origin"] == [X, Y, 50.0]
    assert info["invalid_polygons"] == 0


def test_attributes(db: Path) -> None:
    conn = sqlite3.connect(db)
    function, year, height, storeys, generic, attrs = conn.execute(
        "SELECT function, year_of_construction, measured_height_m, storeys_above_ground, "
        "generic_attributes, attributes FROM buildings WHERE gml_id = 'B'"
    ).fetchone()
    assert function == "1000 | 2000" and year == 1999 and height == 10.0 and storeys == 3
    assert json.loads(attrs)["function"] == ["1000", "2000"]
    assert json.loads(generic) == {
        "owner": "city",
        "rooms": 7,
        "area": {"value": 99.5, "uom": "m2"},
        "survey/accuracy": 0.25,
    }


def test_geometry_variants(db: Path) -> None:
    conn = connect_spatialite(db, read_only=True)
    rows = {
        r[0]: r[1:]
        for r in conn.execute(
            "SELECT coalesce(gml_id, object_gml_id), reversed, n_rings, area_m2, AsText(geom) "
            "FROM geometries"
        )
    }
    assert rows["roof-poly"][1] == 2 and rows["roof-poly"][2] == pytest.approx(96.0)
    assert rows["wall-poly"][2] == pytest.approx(100.0)  # from gml:coordinates
    assert rows["floor-poly"][0] == 1  # OrientableSurface "-": stored reversed
    first = rows["floor-poly"][3].split("((")[1].split(",")
    assert [float(v) for v in first[1].split()[:2]] == [X, Y + 10]  # ring order flipped
    # ImplicitGeometry: template × 2, moved to the reference point.
    table = rows["table"]
    assert table[2] == pytest.approx(4.0)
    assert conn.execute(
        "SELECT MbrMinX(geom), MbrMaxX(geom), ST_MinZ(geom) FROM geometries "
        "WHERE object_gml_id = 'table'"
    ).fetchone() == (X + 3, X + 5, 51.0)
    # The reversed floor's render triangles face down.
    blob = conn.execute(
        "SELECT t.vertices_map FROM render_triangles t JOIN geometries g ON g.id = t.geometry_id "
        "WHERE g.gml_id = 'floor-poly'"
    ).fetchone()[0]
    tri = np.frombuffer(blob, np.float32).reshape(-1, 3, 3)
    assert (np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2] < 0).all()


def test_forward_xlinks_resolve(db: Path) -> None:
    conn = sqlite3.connect(db)
    refs = dict(conn.execute("SELECT target_gml_id, n_polygons FROM geometry_refs"))
    assert refs == {"roof-poly": 1, "floor-poly": 1}
    # The Building's solid points into its own surfaces: no second copy is drawn.
    assert conn.execute("SELECT count(*) FROM geometries WHERE copy_of IS NOT NULL").fetchone() == (
        0,
    )


def test_appearance(db: Path) -> None:
    conn = sqlite3.connect(db)
    red = conn.execute(
        "SELECT id, diffuse_r, diffuse_g, diffuse_b, transparency, shininess, theme "
        "FROM appearances WHERE gml_id = 'red'"
    ).fetchone()
    assert red[1:] == (0.8, 0.1, 0.1, 0.25, 0.5, "summer")
    materials = dict(conn.execute("SELECT gml_id, material_id FROM geometries"))
    assert materials["wall-poly"] == red[0]
    assert materials["roof-poly"] == red[0]  # through the MultiSurface's gml:id
    assert materials["floor-poly"] is None
    render = dict(
        conn.execute(
            "SELECT g.gml_id, t.material_id FROM render_triangles t "
            "JOIN geometries g ON g.id = t.geometry_id"
        )
    )
    assert render["wall-poly"] == red[0]
    uri, ring, st = conn.execute(
        "SELECT a.image_uri, t.ring_gml_id, t.tex_coords FROM appearance_targets t "
        "JOIN appearances a ON a.id = t.appearance_id WHERE a.gml_id = 'tex'"
    ).fetchone()
    assert uri == "tex/wall.jpg" and ring == "wall-ring"
    assert np.frombuffer(st, np.float32).reshape(-1, 2).shape == (5, 2)
    assert conn.execute("SELECT texture_id FROM geometries WHERE gml_id = 'wall-poly'").fetchone()[
        0
    ]


def test_hierarchy_denormalised(db: Path) -> None:
    conn = sqlite3.connect(db)
    room_id, building_id = conn.execute("SELECT id, building_id FROM rooms").fetchone()
    row = conn.execute(
        "SELECT room_id, building_id, parent_gml_id FROM building_furniture"
    ).fetchone()
    assert row == (room_id, building_id, "R")
    assert conn.execute(
        "SELECT count(*), sum(n_triangles) FROM render_triangles WHERE room_id = ?", (room_id,)
    ).fetchone() == (1, 2)


def test_source_files_checksums(db: Path) -> None:
    rows = sqlite3.connect(db).execute("SELECT path, kind, sha256 FROM source_files ORDER BY id")
    sums = [(Path(path).name, kind, sha) for path, kind, sha in rows]
    assert sums == [
        (name, kind, hashlib.sha256((db.parent / name).read_bytes()).hexdigest())
        for name, kind in (("house.gml", "citygml"), ("dtm.xyz", "terrain"))
    ]


def test_terrain_points(db: Path) -> None:
    conn = connect_spatialite(db, read_only=True)
    pts = conn.execute(
        "SELECT x_map_m, y_map_m, z_map_m FROM terrain_points ORDER BY id"
    ).fetchall()
    assert pts == [(0.0, 0.0, -0.5), (10.0, 0.0, -0.25), (0.0, 10.0, 0.0)]
    near = conn.execute(
        "SELECT count(*) FROM terrain_points WHERE ROWID IN (SELECT pkid FROM "
        "idx_terrain_points_geom WHERE xmin <= ? AND xmax >= ? AND ymin <= ? AND ymax >= ?)",
        (X + 1, X - 1, Y + 1, Y - 1),
    ).fetchone()[0]
    assert near == 1


@pytest.mark.parametrize(
    ("name", "epsg"),
    [
        ("EPSG:25832", 25832),
        ("urn:ogc:def:crs:EPSG::25832", 25832),
        ("urn:ogc:def:crs:EPSG:6.12:25833", 25833),
        ("urn:ogc:def:crs,crs:EPSG::25832,crs:EPSG::5783", 25832),
        ("EPSG:25832*EPSG:7837", 25832),
        ("urn:adv:crs:ETRS89_UTM32*DE_DHHN92_NH", 25832),
        ("urn:adv:crs:ETRS89_UTM33*DE_DHHN2016_NH", 25833),
        ("http://www.opengis.net/def/crs/EPSG/0/31467", 31467),
        ("urn:ogc:def:crs:EPSG::4326", 4326),
        ("my-local-grid", None),
        ("EPSG:999999", None),
    ],
)
def test_srs_names(name: str, epsg: int | None) -> None:
    assert horizontal_epsg(name) == epsg


def test_curve_ring_and_geographic_crs_warning(tmp_path: Path) -> None:
    ring = (
        "<gml:Ring><gml:curveMember><gml:LineString><gml:posList>0 0 0 1 0 0 1 1 0</gml:posList>"
        "</gml:LineString></gml:curveMember><gml:curveMember><gml:LineString><gml:posList>"
        "1 1 0 0 1 0 0 0 0</gml:posList></gml:LineString></gml:curveMember></gml:Ring>"
    )
    doc = (
        f'<?xml version="1.0"?><core:CityModel {NS.replace("1.0", "2.0")}><core:cityObjectMember>'
        '<bldg:Building><bldg:lod1MultiSurface><gml:MultiSurface srsName="EPSG:4326">'
        f"<gml:surfaceMember><gml:Polygon><gml:exterior>{ring}</gml:exterior></gml:Polygon>"
        "</gml:surfaceMember></gml:MultiSurface></bldg:lod1MultiSurface></bldg:Building>"
        "</core:cityObjectMember></core:CityModel>"
    )
    src = tmp_path / "ring.gml"
    src.write_text(doc)
    summary = import_files([src], tmp_path / "ring.sqlite", progress=False)
    assert any("geographic" in w for w in summary.files[0].warnings)
    info = database_info(tmp_path / "ring.sqlite")
    assert info["counts"]["Polygon"] == 1 and info["triangles"] == 2
    assert info["polygon_area_m2"] == pytest.approx(1.0)
