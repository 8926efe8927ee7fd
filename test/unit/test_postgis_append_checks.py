"""A PostGIS append's checks read the appended rows only and still refuse what the staging
cannot resolve, each direction of it (a gml:id already there, an xlink:href to a polygon there,
an appearance of either side naming a polygon of the other), leaving the database as it was; and
the statistics of a table are refreshed only where an append adds much to it."""

from __future__ import annotations

from pathlib import Path

import psycopg
import pytest

from cityar_import.errors import CityImportError
from cityar_import.postgis_import import ANALYZE_FRACTION, _tables_to_analyze, import_into_postgis
from cityar_testing.postgres_cluster import PostgisCluster

HEAD = (
    '<?xml version="1.0" encoding="UTF-8"?>\n<core:CityModel xmlns:core="http://www.opengis.net/'
    'citygml/2.0" xmlns:bldg="http://www.opengis.net/citygml/building/2.0" xmlns:app="http://'
    'www.opengis.net/citygml/appearance/2.0" xmlns:gml="http://www.opengis.net/gml" '
    'xmlns:xlink="http://www.w3.org/1999/xlink" gml:id="{model}">\n'
)


def _building(gml_id: str, x0_m: float, polygon: str, extra: str = "") -> str:
    """A Building with one wall polygon ``polygon`` at x0 (EPSG:25832) and ``extra`` inside."""
    x1_m = x0_m + 10.0
    ring = f"{x0_m} 5600010 100 {x1_m} 5600010 100 {x1_m} 5600010 110 {x0_m} 5600010 110"
    return (
        f'<core:cityObjectMember><bldg:Building gml:id="{gml_id}">{extra}'
        f'<bldg:boundedBy><bldg:WallSurface gml:id="W_{gml_id}"><bldg:lod2MultiSurface>'
        f'<gml:MultiSurface srsName="EPSG:25832"><gml:surfaceMember><gml:Polygon gml:id="{polygon}">'
        f"<gml:exterior><gml:LinearRing><gml:posList>{ring} {x0_m} 5600010 100</gml:posList>"
        "</gml:LinearRing></gml:exterior></gml:Polygon></gml:surfaceMember></gml:MultiSurface>"
        "</bldg:lod2MultiSurface></bldg:WallSurface></bldg:boundedBy>"
        "</bldg:Building></core:cityObjectMember>"
    )


def _material(target: str) -> str:
    return (
        "<app:appearance><app:Appearance><app:theme>rgb</app:theme><app:surfaceDataMember>"
        f"<app:X3DMaterial><app:diffuseColor>1 0 0</app:diffuseColor><app:target>#{target}"
        "</app:target></app:X3DMaterial></app:surfaceDataMember></app:Appearance></app:appearance>"
    )


def _file(folder: Path, name: str, *buildings: str) -> Path:
    path = folder / f"{name}.gml"
    path.write_text(HEAD.format(model=f"CM_{name}") + "".join(buildings) + "</core:CityModel>")
    return path


def _ids(url: str) -> list[tuple]:
    with psycopg.connect(url) as conn:
        return conn.execute("SELECT id, gml_id FROM cityar.objects ORDER BY id").fetchall()


def test_an_append_is_refused_for_what_ties_it_to_the_rows_there(
    postgis: PostgisCluster, tmp_path: Path
) -> None:
    # The first file: polygon P1, and a material waiting for a polygon PNEW it lacks.
    first = _file(tmp_path, "first", _building("B1", 0.0, "P1", _material("PNEW")))
    url = postgis.new_database("append_checks")
    import_into_postgis([first], url, progress=False)
    before = _ids(url)
    refused = {
        "is in the database already": _building("B1", 20.0, "P2"),
        "names 'P1', a geometry already": _building(
            "B2", 20.0, "P2", '<bldg:lod2Solid xlink:href="#P1"/>'
        ),
        "an appearance targets 'P1'": _building("B3", 20.0, "P3", _material("P1")),
        "an appearance targets 'PNEW'": _building("B4", 20.0, "PNEW"),
    }
    for k, (reason, building) in enumerate(refused.items()):
        with pytest.raises(CityImportError, match=reason):
            import_into_postgis([_file(tmp_path, f"refused{k}", building)], url, progress=False)
        assert _ids(url) == before
    import_into_postgis([_file(tmp_path, "fine", _building("B5", 20.0, "P5"))], url, progress=False)
    assert [g for _, g in _ids(url)][len(before) :] == ["CM_fine", "B5", "W_B5"]


def test_only_tables_an_append_adds_much_to_are_analyzed(postgis: PostgisCluster) -> None:
    url = postgis.new_database("analyze")
    with psycopg.connect(url) as conn, conn.cursor() as cur:
        cur.execute("CREATE SCHEMA cityar")
        cur.execute("CREATE TABLE cityar.big (id bigint)")
        cur.execute("CREATE TABLE cityar.fresh (id bigint)")
        cur.execute("INSERT INTO cityar.big SELECT generate_series(1, 1000)")
        cur.execute("ANALYZE cityar.big")
        few, many = int(ANALYZE_FRACTION * 1000) - 1, int(ANALYZE_FRACTION * 1000) + 1
        assert _tables_to_analyze(cur, {"big": few, "fresh": 0}) == []
        assert _tables_to_analyze(cur, {"big": many, "fresh": 0}) == ["big"]
        # Never analyzed: its statistics are whatever the first rows make them.
        assert _tables_to_analyze(cur, {"big": few, "fresh": 1}) == ["fresh"]
