"""The orientation node's place (from the city DB or the parameters) and the magnetic → grid
correction there."""

from __future__ import annotations

import datetime as dt
import math
from pathlib import Path

import pytest

from cityar_import.srs import transformer
from cityar_store.city_store import CityStore
from cityar_testing.sensor_data import AACHEN_LAT_DEG, AACHEN_LON_DEG, CRS, DAY
from cityar_tracker.errors import TrackerError
from cityar_tracker.orientation.magnetic_model import (
    declination_rad,
    magnetic_reference,
    meridian_convergence_rad,
)
from cityar_tracker.orientation.place import Place, heading_from_parameters, place_from_parameters

AACHEN = Place(AACHEN_LAT_DEG, AACHEN_LON_DEG, 0.0, CRS)


def test_the_db_gives_the_place_of_its_origin_in_its_crs(lod4_db: Path):
    with CityStore(lod4_db) as store:
        origin, srid = store.origin_model_m.copy(), store.srid
    lon, lat = transformer(srid, "EPSG:4326").transform(origin[0], origin[1])
    # The DB wins over the parameters: its origin and CRS are the map frame.
    place = place_from_parameters(str(lod4_db), 10.0, 20.0, "EPSG:4326")
    assert place == Place(float(lat), float(lon), float(origin[2]), f"EPSG:{srid}")


def test_a_missing_db_is_a_tracker_error_that_names_it(tmp_path: Path):
    missing = tmp_path / "none.sqlite"
    with pytest.raises(TrackerError, match=r"none\.sqlite"):
        place_from_parameters(str(missing), AACHEN_LAT_DEG, AACHEN_LON_DEG, CRS)


def test_without_a_db_the_parameters_give_the_place_at_height_zero():
    place = place_from_parameters("", AACHEN_LAT_DEG, AACHEN_LON_DEG, CRS)
    assert place == AACHEN


def test_without_a_db_or_a_latitude_there_is_no_place():
    assert place_from_parameters("", math.nan, AACHEN_LON_DEG, CRS) is None
    assert place_from_parameters("", AACHEN_LAT_DEG, math.nan, CRS) is None


def test_explicit_corrections_win_over_the_models():
    heading, reference = heading_from_parameters(AACHEN, DAY, 0.01, -0.02)
    assert (heading.declination_rad, heading.meridian_convergence_rad) == (0.01, -0.02)
    assert reference == magnetic_reference(AACHEN_LAT_DEG, AACHEN_LON_DEG, 0.0, DAY)


def test_unset_corrections_come_from_the_models_at_the_place_and_date():
    heading, _ = heading_from_parameters(AACHEN, DAY, math.nan, math.nan)
    assert heading.declination_rad == declination_rad(AACHEN_LAT_DEG, AACHEN_LON_DEG, 0.0, DAY)
    assert heading.meridian_convergence_rad == meridian_convergence_rad(
        AACHEN_LAT_DEG, AACHEN_LON_DEG, CRS
    )
    assert heading.declination_rad != 0.0 and heading.meridian_convergence_rad != 0.0
    later, _ = heading_from_parameters(AACHEN, dt.date(2035, 1, 1), math.nan, math.nan)
    assert later.declination_rad != heading.declination_rad  # the field drifts over the years


def test_a_place_without_a_crs_has_no_meridian_convergence():
    heading, _ = heading_from_parameters(
        Place(AACHEN_LAT_DEG, AACHEN_LON_DEG, 0.0, ""), DAY, math.nan, math.nan
    )
    assert heading.meridian_convergence_rad == 0.0 and heading.declination_rad != 0.0


def test_without_a_place_the_corrections_are_zero_and_there_is_no_field_reference():
    heading, reference = heading_from_parameters(None, DAY, math.nan, math.nan)
    assert (heading.declination_rad, heading.meridian_convergence_rad) == (0.0, 0.0)
    assert reference is None
