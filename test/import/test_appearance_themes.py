"""Appearances: surface data shared by xlink:href between themes, the theme choice, TexCoordGen."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from cityar_import.database_info import database_info
from cityar_import.errors import CityImportError
from cityar_import.importer import import_files
from cityar_tracker.cli import main

NS = (
    'xmlns:core="http://www.opengis.net/citygml/2.0" '
    'xmlns:bldg="http://www.opengis.net/citygml/building/2.0" '
    'xmlns:app="http://www.opengis.net/citygml/appearance/2.0" '
    'xmlns:gml="http://www.opengis.net/gml" xmlns:xlink="http://www.w3.org/1999/xlink"'
)
X, Y = 280100.0, 5657100.0


def _polygon(gml_id: str, z: float) -> str:
    ring = " ".join(f"{X + dx} {Y + dy} {z}" for dx, dy in [(0, 0), (4, 0), (4, 3), (0, 0)])
    return (
        f'<gml:surfaceMember><gml:Polygon gml:id="{gml_id}"><gml:exterior><gml:LinearRing>'
        f"<gml:posList>{ring}</gml:posList></gml:LinearRing></gml:exterior></gml:Polygon>"
        "</gml:surfaceMember>"
    )


def _material(gml_id: str, rgb: str, target: str) -> str:
    return (
        f'<app:surfaceDataMember><app:X3DMaterial gml:id="{gml_id}"><app:diffuseColor>{rgb}'
        f"</app:diffuseColor><app:target>#{target}</app:target></app:X3DMaterial>"
        "</app:surfaceDataMember>"
    )


def _appearance(theme: str, *members: str) -> str:
    return (
        f"<app:appearanceMember><app:Appearance><app:theme>{theme}</app:theme>{''.join(members)}"
        "</app:Appearance></app:appearanceMember>"
    )


def _doc(*appearances: str) -> str:
    return (
        f'<?xml version="1.0"?><core:CityModel {NS}><core:cityObjectMember>'
        '<bldg:Building gml:id="b"><bldg:lod2MultiSurface><gml:MultiSurface '
        f'srsName="EPSG:25832">{_polygon("p1", 10)}{_polygon("p2", 20)}</gml:MultiSurface>'
        "</bldg:lod2MultiSurface></bldg:Building></core:cityObjectMember>"
        f"{''.join(appearances)}</core:CityModel>"
    )


# "autumn" references summer's green before it is defined, "winter" summer's red after.
THEMES = _doc(
    _appearance("autumn", '<app:surfaceDataMember xlink:href="#green"/>'),
    _appearance("summer", _material("red", "1 0 0", "p1"), _material("green", "0 1 0", "p2")),
    _appearance(
        "winter", '<app:surfaceDataMember xlink:href="#red"/>', _material("white", "1 1 1", "p2")
    ),
)


def _colours(db: Path) -> dict[str, tuple[float, float, float] | None]:
    conn = sqlite3.connect(db)
    rows = conn.execute(
        "SELECT g.gml_id, a.diffuse_r, a.diffuse_g, a.diffuse_b FROM geometries g "
        "LEFT JOIN appearances a ON a.id = g.material_id ORDER BY g.gml_id"
    ).fetchall()
    return {r[0]: None if r[1] is None else tuple(r[1:]) for r in rows}


@pytest.fixture
def themes_gml(tmp_path: Path) -> Path:
    src = tmp_path / "themes.gml"
    src.write_text(THEMES)
    return src


def test_first_theme_by_default_and_its_references_resolved(
    tmp_path: Path, themes_gml: Path
) -> None:
    db = tmp_path / "a.sqlite"
    import_files([themes_gml], db, progress=False)
    # "autumn" comes first and holds only a reference to a material defined later.
    assert _colours(db) == {"p1": None, "p2": (0.0, 1.0, 0.0)}
    info = database_info(db)
    assert info["themes"] == ["autumn", "summer", "winter"]
    assert info["appearance_theme"] == "autumn"


@pytest.mark.parametrize(
    ("theme", "colours"),
    [
        ("summer", {"p1": (1.0, 0.0, 0.0), "p2": (0.0, 1.0, 0.0)}),
        ("winter", {"p1": (1.0, 0.0, 0.0), "p2": (1.0, 1.0, 1.0)}),  # red by xlink
    ],
)
def test_theme_choice(tmp_path: Path, themes_gml: Path, theme: str, colours: dict) -> None:
    db = tmp_path / f"{theme}.sqlite"
    import_files([themes_gml], db, progress=False, theme=theme)
    assert _colours(db) == colours
    assert database_info(db)["appearance_theme"] == theme
    conn = sqlite3.connect(db)
    referenced = conn.execute(
        "SELECT class, theme FROM appearances WHERE gml_id = 'red' ORDER BY id"
    ).fetchall()
    assert referenced == [("X3DMaterial", "summer"), ("X3DMaterial", "winter")]


def test_unknown_theme_is_refused_and_leaves_no_database(
    tmp_path: Path, themes_gml: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "none.sqlite"
    with pytest.raises(CityImportError, match=r"theme 'spring'.*'autumn', 'summer', 'winter'"):
        import_files([themes_gml], db, progress=False, theme="spring")
    assert not db.exists() and list(tmp_path.iterdir()) == [themes_gml]
    code = main(["import", str(themes_gml), "--db", str(db), "--no-progress", "--theme", "x"])
    assert code == 1 and "theme 'x'" in capsys.readouterr().err and not db.exists()


def test_cli_theme_and_info_lists_the_themes(
    tmp_path: Path, themes_gml: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "cli.sqlite"
    argv = ["import", str(themes_gml), "--db", str(db), "--no-progress", "--theme", "winter"]
    assert main(argv) == 0
    assert _colours(db)["p2"] == (1.0, 1.0, 1.0)
    capsys.readouterr()
    assert main(["info", str(db)]) == 0
    assert "appearance themes 'autumn', 'summer', 'winter'; applied 'winter'" in (
        capsys.readouterr().out
    )


def test_dangling_surface_data_reference_is_a_warning(tmp_path: Path) -> None:
    src = tmp_path / "dangling.gml"
    src.write_text(_doc(_appearance("t", '<app:surfaceDataMember xlink:href="#nowhere"/>')))
    summary = import_files([src], tmp_path / "d.sqlite", progress=False)
    assert any("#nowhere" in w for w in summary.warnings)
    conn = sqlite3.connect(tmp_path / "d.sqlite")
    assert conn.execute("SELECT count(*) FROM appearances").fetchone() == (0,)


def test_tex_coord_gen_is_kept_and_generated(tmp_path: Path) -> None:
    texture = (
        "<app:surfaceDataMember><app:ParameterizedTexture><app:imageURI>wall.png</app:imageURI>"
        '<app:target uri="#p1"><app:TexCoordGen><app:worldToTexture>1 0 0 0 0 1 0 0 0 0 0 1'
        "</app:worldToTexture></app:TexCoordGen></app:target></app:ParameterizedTexture>"
        "</app:surfaceDataMember>"
    )
    src = tmp_path / "gen.gml"
    src.write_text(_doc(_appearance("t", texture)))
    summary = import_files([src], tmp_path / "g.sqlite", progress=False)
    assert not any("TexCoordGen" in k for k in summary.files[0].skipped)
    with sqlite3.connect(tmp_path / "g.sqlite") as conn:
        (generators,) = conn.execute("SELECT count(*) FROM texture_coord_generators").fetchone()
        (textured,) = conn.execute("SELECT count(*) FROM render_texture_coords").fetchone()
    assert (generators, textured) == (1, 1)


NS3 = (
    'xmlns:core="http://www.opengis.net/citygml/3.0" '
    'xmlns:bldg="http://www.opengis.net/citygml/building/3.0" '
    'xmlns:app="http://www.opengis.net/citygml/appearance/3.0" '
    'xmlns:gml="http://www.opengis.net/gml/3.2" xmlns:xlink="http://www.w3.org/1999/xlink"'
)


def test_citygml3_surface_data_by_xlink(tmp_path: Path) -> None:
    polygons = _polygon("p1", 10) + _polygon("p2", 20)
    red = (
        '<app:surfaceData><app:X3DMaterial gml:id="red"><app:diffuseColor>1 0 0'
        "</app:diffuseColor><app:target>#p1</app:target><app:target>#p2</app:target>"
        "</app:X3DMaterial></app:surfaceData>"
    )
    doc = (
        f'<?xml version="1.0"?><core:CityModel {NS3}><core:cityObjectMember>'
        '<bldg:Building gml:id="b"><core:lod2MultiSurface><gml:MultiSurface '
        f'srsName="EPSG:25832">{polygons}</gml:MultiSurface></core:lod2MultiSurface>'
        "</bldg:Building></core:cityObjectMember>"
        "<core:appearanceMember><app:Appearance><app:theme>day</app:theme>"
        f"{red}</app:Appearance></core:appearanceMember>"
        "<core:appearanceMember><app:Appearance><app:theme>night</app:theme>"
        '<app:surfaceData xlink:href="#red"/></app:Appearance></core:appearanceMember>'
        "</core:CityModel>"
    )
    src = tmp_path / "v3.gml"
    src.write_text(doc)
    db = tmp_path / "v3.sqlite"
    import_files([src], db, progress=False, theme="night")
    assert _colours(db) == {"p1": (1.0, 0.0, 0.0), "p2": (1.0, 0.0, 0.0)}
    assert database_info(db)["themes"] == ["day", "night"]


def test_textures_from_the_first_theme_that_has_them(tmp_path: Path) -> None:
    texture = (
        '<app:surfaceDataMember><app:ParameterizedTexture gml:id="tex">'
        '<app:imageURI>wall.png</app:imageURI><app:target uri="#p1"><app:TexCoordList>'
        '<app:textureCoordinates ring="#r1">0 0 1 0 1 1 0 0</app:textureCoordinates>'
        "</app:TexCoordList></app:target></app:ParameterizedTexture></app:surfaceDataMember>"
    )
    src = tmp_path / "split.gml"
    src.write_text(
        _doc(
            _appearance("colours", _material("red", "1 0 0", "p1")),
            _appearance("photo", texture),
        )
    )
    db = tmp_path / "split.sqlite"
    import_files([src], db, progress=False)
    conn = sqlite3.connect(db)
    rows = conn.execute(
        "SELECT g.gml_id, m.gml_id, t.gml_id FROM geometries g LEFT JOIN appearances m ON "
        "m.id = g.material_id LEFT JOIN appearances t ON t.id = g.texture_id ORDER BY g.gml_id"
    ).fetchall()
    assert rows == [("p1", "red", "tex"), ("p2", None, None)]
    assert database_info(db)["appearance_theme"] == "colours"
