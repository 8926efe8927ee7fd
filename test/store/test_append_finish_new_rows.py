"""An append's finish reads only the rows it added (database_finish.NewRows) and still gives the
answers of importing every file at once: a gml:id of the new file already in the database is
renamed, its xlink:hrefs counted and their polygons copied, a dangling one flagged."""

from __future__ import annotations

from pathlib import Path

import pytest

from cityar_import.importer import import_files
from cityar_import.spatialite import connect_spatialite
from cityar_testing.shifted_citygml import shifted_copy

LOD4 = "lod4_building_v2.gml"
# One of the sample's xlink:hrefs (a room's surface member), made to name nothing in the copy.
HREF = 'xlink:href="#GML_d3981803-d4b0-4b5b-969c-53f657594757"'
# Polygon ids differ (a file's xlink copies follow its own polygons), so polygons and triangles
# are compared by what they are, in a sorted list.
QUERIES = {
    "objects": "SELECT id, gml_id, class, table_name FROM objects ORDER BY id",
    "parents": "SELECT id, gml_id, parent_gml_id FROM openings ORDER BY id",
    "polygons": "SELECT g.object_gml_id, g.gml_id, s.object_gml_id, s.gml_id, g.material_id, "
    "g.texture_id, MbrMinX(g.geom), g.n_triangles FROM geometries g "
    "LEFT JOIN geometries s ON s.id = g.copy_of ORDER BY 1, 2, 3, 4, 7",
    "triangles": "SELECT o.gml_id, r.object_class, r.n_triangles FROM render_triangles r "
    "JOIN objects o ON o.id = r.object_id ORDER BY 1, 2, 3",
    "references": "SELECT object_id, target_gml_id, n_polygons FROM geometry_refs ORDER BY id",
    "bboxes": "SELECT id, min_x, max_x, bbox_source FROM buildings ORDER BY id",
    "warnings": "SELECT kind, count, example FROM import_messages WHERE source_file_id IS NULL "
    "ORDER BY kind",
}


def _answers(db: Path) -> dict[str, list]:
    conn = connect_spatialite(db, read_only=True)
    try:
        return {name: conn.execute(sql).fetchall() for name, sql in QUERIES.items()}
    finally:
        conn.close()


BUILDING = "GML_7b1a5a6f-ddad-4c3d-a507-3eb9ee0a8e68"


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory, sample_citygml: Path) -> list[Path]:
    """The LOD4 sample, and another building 40 m east whose Building has the sample's gml:id
    and one of whose xlink:hrefs names nothing."""
    folder = tmp_path_factory.mktemp("append_finish")
    copy = shifted_copy(sample_citygml / LOD4, folder / "copy.gml", 40.0)
    text = copy.read_text(encoding="utf-8")
    href = HREF.replace("#", "#far_")
    assert text.count(href) == 1 and f'gml:id="far_{BUILDING}"' in text
    text = text.replace(href, 'xlink:href="#GML_nowhere"')
    copy.write_text(text.replace(f"far_{BUILDING}", BUILDING), encoding="utf-8")
    return [sample_citygml / LOD4, copy]


def test_an_append_finds_what_an_import_of_every_file_finds(
    files: list[Path], tmp_path: Path
) -> None:
    appended, at_once = tmp_path / "appended.sqlite", tmp_path / "at_once.sqlite"
    import_files(files[:1], appended, progress=False)
    assert _answers(appended)["warnings"] == []
    import_files(files[1:], appended, progress=False)
    import_files(files, at_once, progress=False)
    got, expected = _answers(appended), _answers(at_once)
    for name in QUERIES:
        assert got[name] == expected[name], name
    kinds = [w[0] for w in got["warnings"]]
    assert any("duplicate gml:id" in k for k in kinds), kinds
    assert any("dangling xlink:href to 1 unknown" in k for k in kinds), kinds
    renamed = [o for o in got["objects"] if o[1].endswith("~dup2")]
    assert [o[1] for o in renamed] == [f"{BUILDING}~dup2"]
    assert renamed[0][0] > min(o[0] for o in got["objects"] if o[1] == BUILDING)
    assert any(p[2] is not None for p in got["polygons"])  # xlink copies made for both files


_NS = (
    'xmlns:core="http://www.opengis.net/citygml/2.0" '
    'xmlns:bldg="http://www.opengis.net/citygml/building/2.0" '
    'xmlns:app="http://www.opengis.net/citygml/appearance/2.0" '
    'xmlns:gml="http://www.opengis.net/gml"'
)
_SQUARE = [(0, 0), (4, 0), (4, 4), (0, 4), (0, 0)]


def _textured(name: str, offset_x_m: float, target: str) -> str:
    """Building ``b<name>`` with square ``sq<name>`` (EPSG:25832), and a texture with its
    coordinates for the square ``target`` (of this file or another)."""
    ring = " ".join(f"{280100.0 + offset_x_m + dx} {5657100.0 + dy} 10.0" for dx, dy in _SQUARE)
    st = " ".join(f"{dx / 4} {dy / 4}" for dx, dy in _SQUARE)
    return (
        f'<?xml version="1.0"?><core:CityModel {_NS}><core:cityObjectMember>'
        f'<bldg:Building gml:id="b{name}"><bldg:lod2MultiSurface><gml:MultiSurface '
        f'srsName="EPSG:25832"><gml:surfaceMember><gml:Polygon gml:id="sq{name}"><gml:exterior>'
        f'<gml:LinearRing gml:id="sq{name}_r"><gml:posList>{ring}</gml:posList></gml:LinearRing>'
        "</gml:exterior></gml:Polygon></gml:surfaceMember></gml:MultiSurface>"
        "</bldg:lod2MultiSurface></bldg:Building></core:cityObjectMember><app:appearanceMember>"
        "<app:Appearance><app:theme>photo</app:theme><app:surfaceDataMember>"
        f"<app:ParameterizedTexture><app:imageURI>{name}.png</app:imageURI>"
        f'<app:target uri="#{target}"><app:TexCoordList><app:textureCoordinates '
        f'ring="#{target}_r">{st}</app:textureCoordinates></app:TexCoordList></app:target>'
        "</app:ParameterizedTexture></app:surfaceDataMember></app:Appearance>"
        "</app:appearanceMember></core:CityModel>"
    )


def test_an_append_textures_old_and_new_polygons_as_an_import_of_both(tmp_path: Path) -> None:
    """The first file's texture waits for the second's square; the second's textures the
    first's square, whose texture coordinates the append then makes."""
    first, second = tmp_path / "first.gml", tmp_path / "second.gml"
    first.write_text(_textured("1", 0.0, "sq2"))
    second.write_text(_textured("2", 10.0, "sq1"))
    appended, at_once = tmp_path / "appended.sqlite", tmp_path / "at_once.sqlite"
    import_files([first], appended, progress=False)
    import_files([second], appended, progress=False)
    import_files([first, second], at_once, progress=False)
    sql = (
        "SELECT r.geometry_id, g.gml_id, r.texture_id, c.st FROM render_triangles r "
        "JOIN geometries g ON g.id = r.geometry_id LEFT JOIN render_texture_coords c "
        "ON c.geometry_id = r.geometry_id ORDER BY 1"
    )
    rows = {}
    for db in (appended, at_once):
        conn = connect_spatialite(db, read_only=True)
        try:
            rows[db] = conn.execute(sql).fetchall()
        finally:
            conn.close()
    assert rows[appended] == rows[at_once]
    # Each square textured by the other file's appearance, with its coordinates.
    assert [(r[1], r[2]) for r in rows[appended]] == [("sq1", 2), ("sq2", 1)]
    assert all(r[3] is not None for r in rows[appended])
