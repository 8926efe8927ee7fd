"""The model CRS from every srsName spelling: horizontal SRID, vertical CRS, local CRSs."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from cityar_import.database_info import database_info
from cityar_import.importer import import_files
from cityar_import.srs import crs_codes, transformer
from cityar_store.city_store import CityStore

NS = (
    'xmlns:core="http://www.opengis.net/citygml/2.0" '
    'xmlns:bldg="http://www.opengis.net/citygml/building/2.0" '
    'xmlns:gml="http://www.opengis.net/gml"'
)
HAMBURG_GK3 = (3565000.0, 5935000.0)


def _doc(srs_attribute: str, x: float, y: float) -> str:
    ring = " ".join(f"{x + dx} {y + dy} 10" for dx, dy in [(0, 0), (4, 0), (4, 3), (0, 0)])
    return (
        f'<?xml version="1.0"?><core:CityModel {NS}><core:cityObjectMember>'
        f'<bldg:Building gml:id="b"><bldg:lod1MultiSurface><gml:MultiSurface {srs_attribute}>'
        "<gml:surfaceMember><gml:Polygon><gml:exterior><gml:LinearRing>"
        f"<gml:posList>{ring}</gml:posList></gml:LinearRing></gml:exterior></gml:Polygon>"
        "</gml:surfaceMember></gml:MultiSurface></bldg:lod1MultiSurface></bldg:Building>"
        "</core:cityObjectMember></core:CityModel>"
    )


@pytest.mark.parametrize(
    ("name", "codes"),
    [
        ("EPSG:25832", (25832, None)),
        ("urn:ogc:def:crs:EPSG::25832", (25832, None)),
        ("urn:x-ogc:def:crs:EPSG:25832", (25832, None)),
        ("https://www.opengis.net/def/crs/EPSG/0/25832", (25832, None)),
        ("http://www.opengis.net/gml/srs/epsg.xml#25832", (25832, None)),
        ("urn:ogc:def:crs,crs:EPSG::25832,crs:EPSG::7837", (25832, 7837)),
        ("EPSG:25832+7837", (25832, 7837)),
        ("EPSG:25832*EPSG:7837", (25832, 7837)),
        (
            "http://www.opengis.net/def/crs-compound?1=http://www.opengis.net/def/crs/EPSG/0/"
            "25832&2=http://www.opengis.net/def/crs/EPSG/0/7837",
            (25832, 7837),
        ),
        ("EPSG:5555", (25832, 5783)),  # UTM 32N + DHHN92 as one compound code
        ("EPSG:7415", (28992, 5709)),  # RD New + NAP
        ("urn:adv:crs:ETRS89_UTM32*DE_DHHN2016_NH", (25832, 7837)),
        ("urn:adv:crs:ETRS89_UTM32*DE_DHHN2016_NH*GCG2016", (25832, 7837)),
        ("urn:adv:crs:ETRS89_UTM33*DE_DHHN92_NH", (25833, 5783)),
        ("urn:adv:crs:DE_DHDN_3GK3*DE_DHHN12_NOH", (31467, 7699)),
        ("urn:adv:crs:ETRS89_3GK3*DE_DHHN2016_NH", (10285, 7837)),
        ("urn:ogc:def:crs:EPSG::4979", (4979, 4979)),  # 3D geographic: ellipsoidal heights
        ("urn:ogc:def:crs:EPSG::5783", (None, 5783)),
        ("urn:adv:crs:ETRS89_3GK2", (None, None)),  # no EPSG code: never guessed
        ("urn:ogc:def:crs:local:CRS:1", (None, None)),
        ("EPSG:999999", (None, None)),
    ],
)
def test_crs_codes(name: str, codes: tuple[int | None, int | None]) -> None:
    assert crs_codes(name) == codes


def test_etrs89_gk3_is_etrs89_not_dhdn() -> None:
    """The same GK3 coordinates on DHDN (EPSG:5677, what ETRS89_3GK3 used to map to) land
    ~450 m from ETRS89's (Bessel's ellipsoid and the datum shift): the datum is the fix."""
    lon, lat = transformer(10285, 4258).transform(*HAMBURG_GK3)
    assert (lon, lat) == pytest.approx((9.99, 53.55), abs=0.02)
    lon_dhdn, lat_dhdn = transformer(5677, 4258).transform(*HAMBURG_GK3)
    x, y = transformer(4258, 25832).transform(lon, lat)
    x_dhdn, y_dhdn = transformer(4258, 25832).transform(lon_dhdn, lat_dhdn)
    assert 300.0 < ((x - x_dhdn) ** 2 + (y - y_dhdn) ** 2) ** 0.5 < 600.0


def test_import_stores_a_crs_newer_than_spatialite_and_the_vertical_crs(tmp_path: Path) -> None:
    src = tmp_path / "hamburg.gml"
    src.write_text(_doc('srsName="urn:adv:crs:ETRS89_3GK3*DE_DHHN2016_NH"', *HAMBURG_GK3))
    db = tmp_path / "hamburg.sqlite"
    import_files([src], db, progress=False)
    info = database_info(db)
    assert info["srid"] == 10285 and info["counts"]["Polygon"] == 1
    conn = sqlite3.connect(db)
    meta = dict(conn.execute("SELECT key, value FROM metadata").fetchall())
    assert meta["vertical_srid"] == "7837"
    (srid, name) = conn.execute(
        "SELECT srid, ref_sys_name FROM spatial_ref_sys WHERE srid = 10285"
    ).fetchone()
    assert srid == 10285 and "Gauss-Kruger zone 3" in name
    (column_srid,) = conn.execute(
        "SELECT srid FROM geometry_columns WHERE f_table_name = 'geometries'"
    ).fetchone()
    assert column_srid == 10285
    with CityStore(db) as store:
        assert (store.srid, store.vertical_srid) == (10285, 7837)


@pytest.mark.parametrize("srs_attribute", ["", 'srsName="urn:ogc:def:crs:local:CRS:1"'])
def test_local_crs_is_srid_0_in_metres_with_a_plain_warning(
    tmp_path: Path, srs_attribute: str
) -> None:
    src = tmp_path / "site.gml"
    src.write_text(_doc(srs_attribute, 100.0, 200.0))
    summary = import_files([src], tmp_path / "site.sqlite", progress=False)
    (warning,) = [w for w in summary.files[0].warnings if "SRID 0" in w]
    assert "local CRS in metres" in warning and "GNSS" in warning
    info = database_info(tmp_path / "site.sqlite")
    assert info["srid"] == 0 and info["polygon_area_m2"] == pytest.approx(6.0)
    conn = sqlite3.connect(tmp_path / "site.sqlite")
    meta = dict(conn.execute("SELECT key, value FROM metadata").fetchall())
    assert meta["vertical_srid"] == "0"
