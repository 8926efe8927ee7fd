"""The one cached CRS transformer: shared per CRS pair, x/y axis order, exact round trip."""

from __future__ import annotations

import pyproj
import pytest

from cityar_import.srs import transformer

# A point in Aachen's centre in ETRS89 / UTM 32N (EPSG:25832), metres, and where it lies in
# WGS84 (degrees).
AACHEN_UTM32_M = (294000.0, 5628000.0)
AACHEN_LON_LAT_DEG = (6.0786008, 50.7671399)


def test_the_same_crs_pair_gives_the_same_transformer_object() -> None:
    assert transformer(25832, 4326) is transformer(25832, 4326)
    assert transformer(25832, 4326) is not transformer(4326, 25832)


def test_a_pyproj_crs_is_cached_like_its_epsg_code() -> None:
    crs = pyproj.CRS.from_epsg(25832)
    assert transformer(crs, "EPSG:4326") is transformer(pyproj.CRS.from_epsg(25832), "EPSG:4326")


def test_utm32_to_wgs84_gives_longitude_first_near_aachen() -> None:
    lon, lat = transformer(25832, 4326).transform(*AACHEN_UTM32_M)
    assert lon == pytest.approx(AACHEN_LON_LAT_DEG[0], abs=1e-6)
    assert lat == pytest.approx(AACHEN_LON_LAT_DEG[1], abs=1e-6)


def test_a_point_near_aachen_round_trips_to_below_a_millimetre() -> None:
    lon, lat = transformer(25832, 4326).transform(*AACHEN_UTM32_M)
    x, y = transformer(4326, 25832).transform(lon, lat)
    assert abs(x - AACHEN_UTM32_M[0]) < 1e-3
    assert abs(y - AACHEN_UTM32_M[1]) < 1e-3


def test_an_unknown_crs_raises_pyprojs_error() -> None:
    with pytest.raises(pyproj.exceptions.CRSError):
        transformer(4326, "EPSG:999999")
