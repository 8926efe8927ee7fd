"""Every shared sample file imports with the per-class counts the XML itself has.

The expected counts are computed here, independently of the importer, by streaming each file with
lxml and counting elements by namespace-agnostic local name (skipping the subtrees of top-level
features the importer does not handle, whose polygons it rightly leaves out).
"""

from __future__ import annotations

import json
import sqlite3
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from lxml import etree

from cityar_import.database_info import database_info
from cityar_import.errors import CityImportError
from cityar_import.importer import import_files
from cityar_import.schema import OBJECT_TABLES, TABLE_OF_CLASS
from cityar_import.spatialite import connect_spatialite

SAMPLES = [
    "BridgeAndBuilding.gml",
    "Building_LOD2-EPSG25832.gml",
    "Building_LOD3-EPSG25832.gml",
    "Building_and_garage_LOD2-EPSG25832.gml",
    "LoD2_32_280_5657_1_NW.gml",
    "b1_lod2_cs_w_sem.gml",
    "berlin_open_data_sample_data.citygml",
    "lod4_building_v2.gml",
    "all_feature_classes_v2.gml",
]
EXPECTED_SRID = {
    "LoD2_32_280_5657_1_NW.gml": 25832,
    "berlin_open_data_sample_data.citygml": 25833,
    "lod4_building_v2.gml": 25832,
    "Building_LOD2-EPSG25832.gml": 25832,
    "b1_lod2_cs_w_sem.gml": 0,  # no srsName anywhere in the file
}
COUNTED = set(TABLE_OF_CLASS) | {"Polygon", "Triangle", "X3DMaterial", "ParameterizedTexture"}
MEMBERS = {"cityObjectMember", "featureMember"}


def expected_counts(path: Path) -> Counter[str]:
    """Count classes by local name, skipping top-level features that are not buildings/relief."""
    counts: Counter[str] = Counter()
    stack: list[str] = []
    skipping_depth: int | None = None
    for event, el in etree.iterparse(str(path), events=("start", "end")):
        name = etree.QName(el).localname
        if event == "start":
            entering_unknown = stack and stack[-1] in MEMBERS and name not in TABLE_OF_CLASS
            if skipping_depth is None and entering_unknown:
                skipping_depth = len(stack)
            if skipping_depth is None and name in COUNTED:
                counts[name] += 1
            stack.append(name)
        else:
            stack.pop()
            if skipping_depth is not None and len(stack) == skipping_depth:
                skipping_depth = None
            if not stack or stack[-1] in MEMBERS:
                el.clear()
    return counts


@pytest.fixture(scope="module")
def imported(sample_citygml: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("samples")
    dbs = {}
    for name in SAMPLES:
        db = out / f"{Path(name).stem}.sqlite"
        import_files([sample_citygml / name], db, progress=False)
        dbs[name] = db
    return dbs


@pytest.mark.parametrize("name", SAMPLES)
def test_counts_match_the_xml(name: str, imported: dict[str, Path], sample_citygml: Path) -> None:
    expected = expected_counts(sample_citygml / name)
    info = database_info(imported[name])
    got = {k: v for k, v in info["counts"].items() if v}  # type: ignore[union-attr]
    want = {k: v for k, v in expected.items() if v}
    assert got == want


@pytest.mark.parametrize("name", SAMPLES)
def test_triangles_cover_the_polygons(name: str, imported: dict[str, Path]) -> None:
    info = database_info(imported[name])
    assert info["triangles"] > 0
    poly, tri = info["polygon_area_m2"], info["triangulated_area_m2"]
    assert poly > 0
    assert abs(tri - poly) <= 1e-3 * poly  # non-planar polygons' 3D area differs slightly
    conn = sqlite3.connect(imported[name])
    rows = conn.execute(
        "SELECT area_m2, triangulated_area_m2 FROM geometries WHERE valid = 1"
    ).fetchall()
    areas = np.array(rows)
    # Valid real polygons may be up to 1 cm off their plane, so a small polygon's 3D triangle area
    # can differ from its in-plane ring area by ~0.5 %; exactly planar ones agree to 1e-6
    # (test_triangulation), and the file-wide sums above agree to 1e-3.
    assert np.allclose(areas[:, 1], areas[:, 0], rtol=1e-2, atol=1e-9)


@pytest.mark.parametrize("name", SAMPLES)
def test_render_triangles_lie_on_their_polygons(name: str, imported: dict[str, Path]) -> None:
    """Each polygon's triangles (map frame + origin) lie inside its geometry's MBR (model CRS)."""
    conn = connect_spatialite(imported[name], read_only=True)
    origin = np.array(
        json.loads(conn.execute("SELECT value FROM metadata WHERE key = 'origin'").fetchone()[0])
    )
    rows = conn.execute(
        "SELECT t.n_triangles, t.vertices_map, MbrMinX(g.geom), MbrMinY(g.geom), "
        "ST_MinZ(g.geom), MbrMaxX(g.geom), MbrMaxY(g.geom), ST_MaxZ(g.geom) "
        "FROM render_triangles t JOIN geometries g ON g.id = t.geometry_id"
    ).fetchall()
    assert rows
    for n, blob, *mbr in rows:
        xyz = np.frombuffer(blob, np.float32).reshape(n * 3, 3).astype(np.float64) + origin
        lo, hi = np.array(mbr[:3]), np.array(mbr[3:])
        assert (xyz >= lo - 0.01).all() and (xyz <= hi + 0.01).all()


def test_object_bboxes_hold_their_geometry(imported: dict[str, Path]) -> None:
    conn = connect_spatialite(imported["LoD2_32_280_5657_1_NW.gml"], read_only=True)
    outside = conn.execute(
        "SELECT count(*) FROM geometries g JOIN boundary_surfaces s ON s.id = g.object_id "
        "WHERE MbrMinX(g.geom) < s.min_x - 1e-6 OR MbrMaxX(g.geom) > s.max_x + 1e-6 "
        "OR MbrMinY(g.geom) < s.min_y - 1e-6 OR MbrMaxY(g.geom) > s.max_y + 1e-6"
    ).fetchone()[0]
    assert outside == 0
    assert conn.execute("SELECT count(*) FROM buildings WHERE min_x IS NULL").fetchone() == (0,)


@pytest.mark.parametrize("name", sorted(EXPECTED_SRID))
def test_srid(name: str, imported: dict[str, Path]) -> None:
    assert database_info(imported[name])["srid"] == EXPECTED_SRID[name]


def test_xlinks_resolve_and_semantics(imported: dict[str, Path]) -> None:
    conn = sqlite3.connect(imported["LoD2_32_280_5657_1_NW.gml"])
    n_refs, dangling = conn.execute(
        "SELECT count(*), sum(n_polygons = 0) FROM geometry_refs"
    ).fetchone()
    assert n_refs == 1144 and dangling == 0
    # Every surface belongs to a building; parts point at their building.
    assert conn.execute(
        "SELECT count(*) FROM boundary_surfaces WHERE building_id IS NULL"
    ).fetchone() == (0,)
    assert conn.execute(
        "SELECT count(*) FROM building_parts p JOIN buildings b ON b.id = p.parent_id "
        "WHERE p.building_id = b.id"
    ).fetchone() == (50,)
    heights = conn.execute("SELECT count(*) FROM buildings WHERE measured_height_m > 0").fetchone()[
        0
    ]
    assert heights > 0


@pytest.mark.parametrize(
    "name",
    ["lod4_building_v2.gml", "b1_lod2_cs_w_sem.gml", "Building_and_garage_LOD2-EPSG25832.gml"],
)
def test_reversed_xlink_references(
    imported: dict[str, Path], sample_citygml: Path, name: str
) -> None:
    """An OrientableSurface "-" over an xlink:href'd base surface is a reversed reference, and
    the copy made for an opening or a surface (the LOD4 room's door and windows) is the source
    polygon with its ring reversed."""
    gml = etree.parse(str(sample_citygml / name))
    gml_ns, xlink = "{http://www.opengis.net/gml}", "{http://www.w3.org/1999/xlink}href"
    expected = sum(
        1
        for el in gml.iter(f"{gml_ns}OrientableSurface")
        if el.get("orientation", "+").strip() == "-"
        and any(b.get(xlink) for b in el.iter(f"{gml_ns}baseSurface"))
    )
    assert expected > 0
    conn = connect_spatialite(imported[name], read_only=True)
    assert conn.execute("SELECT count(*) FROM geometry_refs WHERE reversed = 1").fetchone() == (
        expected,
    )
    copies = conn.execute(
        "SELECT g.reversed, s.reversed, AsBinary(g.geom), AsBinary(ST_Reverse(s.geom)), r.reversed "
        "FROM geometries g JOIN geometries s ON s.id = g.copy_of "
        "JOIN geometry_refs r ON r.object_id = g.object_id AND r.target_gml_id = s.gml_id"
    ).fetchall()
    for copy_reversed, source_reversed, copy_wkb, reversed_source_wkb, ref_reversed in copies:
        if ref_reversed:
            assert copy_reversed == 1 - source_reversed and copy_wkb == reversed_source_wkb
        else:
            assert copy_reversed == source_reversed
    if name == "lod4_building_v2.gml":
        assert sum(c[4] for c in copies) == 3  # the room's door and its two windows


def test_lod4_room_and_openings(imported: dict[str, Path]) -> None:
    conn = sqlite3.connect(imported["lod4_building_v2.gml"])
    (room_id,) = conn.execute("SELECT id FROM rooms").fetchone()
    assert conn.execute(
        "SELECT count(*) FROM building_furniture WHERE room_id = ?", (room_id,)
    ).fetchone() == (1,)
    classes = dict(conn.execute("SELECT class, count(*) FROM openings GROUP BY class").fetchall())
    assert classes == {"Door": 2, "Window": 4}
    # Each opening has its own render triangles and a bbox.
    assert conn.execute(
        "SELECT count(*) FROM openings o WHERE min_x IS NOT NULL AND EXISTS "
        "(SELECT 1 FROM render_triangles t WHERE t.object_id = o.id)"
    ).fetchone() == (6,)
    holes = conn.execute("SELECT count(*) FROM geometries WHERE n_rings > 1").fetchone()[0]
    assert holes > 0
    tin = conn.execute("SELECT count(*) FROM terrain_triangles").fetchone()[0]
    assert tin == 9


def test_city_model_bbox_holds_its_buildings(imported: dict[str, Path]) -> None:
    conn = sqlite3.connect(imported["LoD2_32_280_5657_1_NW.gml"])
    outside = conn.execute(
        "SELECT count(*) FROM buildings b JOIN city_models m ON m.id = b.city_model_id "
        "WHERE b.min_x < m.min_x OR b.max_x > m.max_x OR b.min_y < m.min_y OR b.max_y > m.max_y "
        "OR b.min_z < m.min_z OR b.max_z > m.max_z"
    ).fetchone()[0]
    assert outside == 0


def model_envelope(path: Path) -> tuple[float, ...] | None:
    """The CityModel's own gml:Envelope (min x, y, z, max x, y, z), read here with lxml."""
    for _, el in etree.iterparse(str(path), events=("end",)):
        name = etree.QName(el).localname
        if name in MEMBERS:
            return None
        if name == "Envelope" and etree.QName(el.getparent().getparent()).localname == "CityModel":
            lower, upper = (np.array((c.text or "").split(), float) for c in el)
            return (*np.minimum(lower, upper).tolist(), *np.maximum(lower, upper).tolist())
    return None


def objects_union(conn: sqlite3.Connection) -> dict[int, tuple[float, ...]]:
    """By city model id, the union of the bboxes of every object of the model, in SQL."""
    parts = " UNION ALL ".join(
        f"SELECT city_model_id, min_x, min_y, min_z, max_x, max_y, max_z FROM {t}"
        for t in OBJECT_TABLES
        if t != "city_models"
    )
    rows = conn.execute(
        f"SELECT city_model_id, min(min_x), min(min_y), min(min_z), max(max_x), max(max_y), "
        f"max(max_z) FROM ({parts}) WHERE min_x IS NOT NULL GROUP BY city_model_id"
    )
    return {model: tuple(box) for model, *box in rows}


def assert_model_bbox(conn: sqlite3.Connection, model_id: int, envelope: tuple | None) -> None:
    """The model's bbox is its envelope widened to all its objects (or theirs alone)."""
    content = objects_union(conn)[model_id]
    *bbox, source = conn.execute(
        "SELECT min_x, min_y, min_z, max_x, max_y, max_z, bbox_source FROM city_models "
        "WHERE id = ?",
        (model_id,),
    ).fetchone()
    if envelope is None:
        assert (tuple(bbox), source) == (content, "computed")
    else:
        union = (*np.minimum(envelope[:3], content[:3]), *np.maximum(envelope[3:], content[3:]))
        assert tuple(bbox) == union
        assert source == ("envelope" if union == envelope else "envelope+computed")
    # The R*Tree holds float32 bounds: at UTM coordinates within a metre.
    assert conn.execute(
        "SELECT min_x, min_y, min_z, max_x, max_y, max_z FROM object_bbox_rtree WHERE id = ?",
        (model_id,),
    ).fetchone() == pytest.approx(bbox, abs=1.0)


@pytest.mark.parametrize("name", SAMPLES)
def test_city_model_bbox_is_its_envelope_and_objects(
    name: str, imported: dict[str, Path], sample_citygml: Path
) -> None:
    conn = sqlite3.connect(imported[name])
    (model_id,) = conn.execute("SELECT id FROM city_models").fetchone()
    assert_model_bbox(conn, model_id, model_envelope(sample_citygml / name))


_X, _Y = 458800.0, 5438300.0
_ENVELOPED_ELSEWHERE = f"""<?xml version="1.0" encoding="UTF-8"?>
<core:CityModel xmlns:core="http://www.opengis.net/citygml/2.0"
 xmlns:bldg="http://www.opengis.net/citygml/building/2.0" xmlns:gml="http://www.opengis.net/gml"
 xmlns:xlink="http://www.w3.org/1999/xlink">
 <core:cityObjectMember><bldg:Building gml:id="B">
  <bldg:boundedBy><bldg:WallSurface gml:id="W1">
   <gml:boundedBy><gml:Envelope srsName="EPSG:25832">
    <gml:lowerCorner>{_X} {_Y} 50</gml:lowerCorner><gml:upperCorner>{_X + 1} {_Y + 1} 51</gml:upperCorner>
   </gml:Envelope></gml:boundedBy>
   <bldg:lod2MultiSurface><gml:MultiSurface><gml:surfaceMember>
    <gml:Polygon gml:id="far"><gml:exterior><gml:LinearRing><gml:posList srsDimension="3">
     {_X + 10} {_Y + 10} 50 {_X + 11} {_Y + 10} 50 {_X + 11} {_Y + 10} 60 {_X + 10} {_Y + 10} 50
    </gml:posList></gml:LinearRing></gml:exterior></gml:Polygon>
   </gml:surfaceMember></gml:MultiSurface></bldg:lod2MultiSurface>
  </bldg:WallSurface></bldg:boundedBy>
  <bldg:boundedBy><bldg:WallSurface gml:id="W2">
   <bldg:lod2MultiSurface xlink:href="#far"/>
  </bldg:WallSurface></bldg:boundedBy>
 </bldg:Building></core:cityObjectMember>
</core:CityModel>
"""


def test_city_model_bbox_holds_xlinked_copies_and_appends(
    tmp_path: Path, sample_citygml: Path
) -> None:
    """A polygon outside its owner's envelope, xlink:href'd by another surface: the copy's bbox
    widens the city model's (no envelope: its objects' alone). An appended file's model gets its
    own bbox; the first model's stays."""
    gml = tmp_path / "enveloped_elsewhere.gml"
    gml.write_text(_ENVELOPED_ELSEWHERE, encoding="utf-8")
    db = tmp_path / "city.sqlite"
    import_files([gml], db, progress=False)
    conn = sqlite3.connect(db)
    assert conn.execute("SELECT min_x, max_x FROM boundary_surfaces ORDER BY id").fetchall() == [
        (_X, _X + 1),  # W1: its envelope
        (_X + 10, _X + 11),  # W2: the copy of "far"
    ]
    assert_model_bbox(conn, 1, None)
    assert conn.execute("SELECT max_x FROM city_models").fetchone() == (_X + 11,)
    first = conn.execute("SELECT * FROM city_models").fetchall()
    conn.close()
    second = sample_citygml / "Building_LOD2-EPSG25832.gml"
    import_files([second], db, progress=False)
    conn = sqlite3.connect(db)
    models = [m for (m,) in conn.execute("SELECT id FROM city_models ORDER BY id")]
    assert len(models) == 2
    assert conn.execute("SELECT * FROM city_models WHERE id = ?", (models[0],)).fetchall() == first
    assert_model_bbox(conn, models[1], model_envelope(second))


def test_info_json_has_the_contract_keys(
    imported: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    from cityar_tracker.cli import main

    assert main(["info", str(imported["lod4_building_v2.gml"]), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert set(info) == {
        "counts", "srid", "vertical_srid", "bbox", "origin", "triangles", "polygon_area_m2",
        "triangulated_area_m2", "invalid_polygons", "themes", "appearance_theme",
    }  # fmt: skip
    assert len(info["bbox"]) == 6 and len(info["origin"]) == 3
    assert info["counts"]["Door"] == 2 and info["counts"]["Room"] == 1
    assert main(["info", str(imported["lod4_building_v2.gml"])]) == 0
    assert "Window" in capsys.readouterr().out


def test_append_keeps_origin_and_adds_up(sample_citygml: Path, tmp_path: Path) -> None:
    db = tmp_path / "two.sqlite"
    import_files([sample_citygml / "lod4_building_v2.gml"], db, progress=False)
    first = database_info(db)
    import_files([sample_citygml / "Building_LOD2-EPSG25832.gml"], db, progress=False)
    second = database_info(db)
    assert second["origin"] == first["origin"]
    assert second["counts"]["Building"] == 2
    assert second["counts"]["Polygon"] == first["counts"]["Polygon"] + 7
    conn = sqlite3.connect(db)
    assert conn.execute("SELECT count(*) FROM geometries WHERE copy_of IS NOT NULL").fetchone() == (
        3,
    )
    ids = [r[0] for r in conn.execute("SELECT id FROM objects ORDER BY id")]
    assert ids == list(range(1, len(ids) + 1))
    other_crs = sample_citygml / "berlin_open_data_sample_data.citygml"
    with pytest.raises(CityImportError, match="differs from the database"):
        import_files([other_crs], db, progress=False)
    assert database_info(db) == second
