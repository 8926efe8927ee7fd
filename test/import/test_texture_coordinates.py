"""Texture coordinates at import: TexCoordList, TexCoordGen (2.0 and 3.0), CityJSON's values."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from cityar_import.importer import import_files
from cityar_import.texture_coordinates import generated_st, ring_st_pairs, vertex_st

X, Y, Z = 280100.0, 5657100.0, 10.0
SQUARE = [(0, 0), (4, 0), (4, 4), (0, 4), (0, 0)]  # 4 m, counter-clockwise seen from above
# s = dx / 4, t = dy / 4 as a TexCoordGen: row by row, homogeneous q = 1.
WORLD_TO_TEXTURE = f"0.25 0 0 {-X / 4} 0 0.25 0 {-Y / 4} 0 0 0 1"
LIST = " ".join(f"{dx / 4} {dy / 4}" for dx, dy in SQUARE)

NS2 = (
    'xmlns:core="http://www.opengis.net/citygml/2.0" '
    'xmlns:bldg="http://www.opengis.net/citygml/building/2.0" '
    'xmlns:app="http://www.opengis.net/citygml/appearance/2.0" '
    'xmlns:gml="http://www.opengis.net/gml"'
)
NS3 = (
    'xmlns:core="http://www.opengis.net/citygml/3.0" '
    'xmlns:bldg="http://www.opengis.net/citygml/building/3.0" '
    'xmlns:app="http://www.opengis.net/citygml/appearance/3.0" '
    'xmlns:gml="http://www.opengis.net/gml/3.2"'
)


def _square(offset_x: float) -> str:
    ring = " ".join(f"{X + offset_x + dx} {Y + dy} {Z}" for dx, dy in SQUARE)
    return (
        '<gml:surfaceMember><gml:Polygon gml:id="sq"><gml:exterior><gml:LinearRing gml:id="sq_r">'
        f"<gml:posList>{ring}</gml:posList></gml:LinearRing></gml:exterior></gml:Polygon>"
        "</gml:surfaceMember>"
    )


def _citygml2(target: str) -> str:
    return (
        f'<?xml version="1.0"?><core:CityModel {NS2}><core:cityObjectMember>'
        '<bldg:Building gml:id="b"><bldg:lod2MultiSurface><gml:MultiSurface '
        f'srsName="EPSG:25832">{_square(0)}</gml:MultiSurface></bldg:lod2MultiSurface>'
        "</bldg:Building></core:cityObjectMember><app:appearanceMember><app:Appearance>"
        "<app:theme>photo</app:theme><app:surfaceDataMember><app:ParameterizedTexture>"
        f"<app:imageURI>wall.png</app:imageURI>{target}</app:ParameterizedTexture>"
        "</app:surfaceDataMember></app:Appearance></app:appearanceMember></core:CityModel>"
    )


TEX_COORD_LIST = (
    '<app:target uri="#sq"><app:TexCoordList><app:textureCoordinates ring="#sq_r">'
    f"{LIST}</app:textureCoordinates></app:TexCoordList></app:target>"
)
TEX_COORD_GEN = (
    '<app:target uri="#sq"><app:TexCoordGen><app:worldToTexture>'
    f"{WORLD_TO_TEXTURE}</app:worldToTexture></app:TexCoordGen></app:target>"
)
CITYGML3_GEN = (
    f'<?xml version="1.0"?><core:CityModel {NS3}><core:cityObjectMember>'
    '<bldg:Building gml:id="b"><core:lod2MultiSurface><gml:MultiSurface '
    f'srsName="EPSG:25832">{_square(0)}</gml:MultiSurface></core:lod2MultiSurface>'
    "</bldg:Building></core:cityObjectMember><core:appearanceMember><app:Appearance>"
    "<app:theme>photo</app:theme><app:surfaceData><app:ParameterizedTexture>"
    "<app:imageURI>wall.png</app:imageURI><app:textureParameterization><app:TextureAssociation>"
    "<app:target>#sq</app:target><app:textureParameterization><app:TexCoordGen>"
    f"<app:worldToTexture>{WORLD_TO_TEXTURE}</app:worldToTexture></app:TexCoordGen>"
    "</app:textureParameterization></app:TextureAssociation></app:textureParameterization>"
    "</app:ParameterizedTexture></app:surfaceData></app:Appearance></core:appearanceMember>"
    "</core:CityModel>"
)


def _import(tmp_path: Path, name: str, text: str) -> sqlite3.Connection:
    src = tmp_path / name
    src.write_text(text)
    db = tmp_path / f"{name}.sqlite"
    import_files([src], db, progress=False)
    return sqlite3.connect(db)


def _vertex_st(conn: sqlite3.Connection) -> dict[tuple[float, float], tuple[float, float]]:
    """(s, t) by the render vertex's (x, y) in the map frame."""
    (blob, st_blob), *others = conn.execute(
        "SELECT r.vertices_map, c.st FROM render_triangles r JOIN render_texture_coords c "
        "ON c.geometry_id = r.geometry_id AND c.texture_id = r.texture_id"
    ).fetchall()
    assert not others
    vertices = np.frombuffer(blob, "<f4").reshape(-1, 3)
    st = np.frombuffer(st_blob, "<f4").reshape(-1, 2)
    assert len(st) == len(vertices) == 6
    return {
        (round(float(v[0]), 3), round(float(v[1]), 3)): (round(float(a), 4), round(float(b), 4))
        for v, (a, b) in zip(vertices, st, strict=True)
    }


def test_tex_coord_list_and_gen_give_the_same_coordinates(tmp_path: Path) -> None:
    listed = _vertex_st(_import(tmp_path, "list.gml", _citygml2(TEX_COORD_LIST)))
    generated = _import(tmp_path, "gen.gml", _citygml2(TEX_COORD_GEN))
    assert _vertex_st(generated) == listed
    # The corners' coordinates as the list gives them (the map origin is the square's corner).
    assert listed == {
        (0.0, 0.0): (0, 0),
        (4.0, 0.0): (1, 0),
        (4.0, 4.0): (1, 1),
        (0.0, 4.0): (0, 1),
    }
    # The generated coordinates are stored as a TexCoordList's: one row per ring, file order.
    rows = generated.execute(
        "SELECT target_gml_id, tex_coords FROM appearance_targets WHERE tex_coords IS NOT NULL"
    ).fetchall()
    assert [r[0] for r in rows] == ["sq"]
    np.testing.assert_allclose(
        np.frombuffer(rows[0][1], "<f4"), np.array(LIST.split(), float), atol=1e-6
    )
    assert generated.execute("SELECT count(*) FROM appearance_targets").fetchone()[0] == 1


def test_citygml3_tex_coord_gen(tmp_path: Path) -> None:
    listed = _vertex_st(_import(tmp_path, "list.gml", _citygml2(TEX_COORD_LIST)))
    assert _vertex_st(_import(tmp_path, "gen3.gml", CITYGML3_GEN)) == listed


def test_cityjson_texture_values_give_the_coordinates(tmp_path: Path) -> None:
    doc = {
        "type": "CityJSON",
        "version": "2.0",
        "transform": {"scale": [0.001, 0.001, 0.001], "translate": [X, Y, Z]},
        "metadata": {"referenceSystem": "https://www.opengis.net/def/crs/EPSG/0/25832"},
        "vertices": [[0, 0, 0], [4000, 0, 0], [4000, 4000, 0], [0, 4000, 0]],
        "appearance": {
            "textures": [{"type": "PNG", "image": "wall.png"}],
            "vertices-texture": [[0, 0], [1, 0], [1, 1], [0, 1]],
        },
        "CityObjects": {
            "b": {
                "type": "Building",
                "geometry": [
                    {
                        "type": "MultiSurface",
                        "lod": "2",
                        "boundaries": [[[0, 1, 2, 3]]],
                        "texture": {"photo": {"values": [[[0, 0, 1, 2, 3]]]}},
                    }
                ],
            }
        },
    }
    listed = _vertex_st(_import(tmp_path, "list.gml", _citygml2(TEX_COORD_LIST)))
    assert _vertex_st(_import(tmp_path, "sq.city.json", json.dumps(doc))) == listed


def test_a_vertex_off_the_rings_takes_the_fitted_affine_map() -> None:
    ring = np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0], [0, 1, 0], [0, 0, 0]], float)
    st = ring[:, :2] * [0.5, 1.0]
    points, coords = ring_st_pairs([ring], [st])  # type: ignore[misc]
    out = vertex_st(np.array([[2, 1, 0], [1, 0.5, 0]], float), points, coords)
    np.testing.assert_allclose(out, [[1, 1], [0.5, 0.5]], atol=1e-9)


def test_generated_coordinates_divide_by_q() -> None:
    matrix = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 2]], float)
    np.testing.assert_allclose(generated_st(matrix, np.array([[4.0, 6.0, 1.0]])), [[2, 3]])
    assert np.isnan(generated_st(np.zeros((3, 4)), np.ones((1, 3)))).all()


@pytest.mark.parametrize("lists", [[], [np.zeros((7, 2))]])
def test_lists_that_fit_no_ring_give_none(lists: list[np.ndarray]) -> None:
    assert ring_st_pairs([np.zeros((5, 3))], lists) is None
