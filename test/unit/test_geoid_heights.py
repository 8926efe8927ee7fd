"""GNSS ellipsoidal heights <-> model heights through the shipped EGM96 grid."""

from __future__ import annotations

import numpy as np
import pytest

from cityar_import.geoid_heights import geoid_undulation_m, model_heights

# NGA's published EGM96 check values (lat, lon in degrees east, N in m), computed from the
# spherical harmonics; the 15' grid reproduces them to a few cm.
NGA_EGM96 = [
    (38.6281550, 269.7791550, -31.628),
    (-14.6212170, 305.0211140, -2.969),
    (46.8743190, 102.4487290, -43.575),
    (-23.6174460, 133.8747120, 15.871),
    (38.6254730, 359.9995000, 50.066),
    (-0.4667440, 0.0023000, 17.329),
]


@pytest.mark.parametrize(("lat", "lon", "n_m"), NGA_EGM96)
def test_the_grid_is_applied_and_matches_nga(lat: float, lon: float, n_m: float) -> None:
    # A grid PROJ did not find would give 0 m here, not the published value.
    lon180 = lon - 360.0 if lon > 180.0 else lon
    assert float(geoid_undulation_m(lat, lon180)) == pytest.approx(n_m, abs=0.1)


def test_german_heights_are_about_47_m_below_the_phones() -> None:
    heights = model_heights(7837)  # DHHN2016
    assert heights.through_geoid and heights.accuracy_m == 2.0
    assert "GCG2016" in heights.description
    munich_model_m = 519.0
    h_m = float(heights.ellipsoidal_height_m(48.137, 11.575, munich_model_m))
    assert h_m - munich_model_m == pytest.approx(45.5, abs=1.0)
    assert float(heights.model_height_m(48.137, 11.575, h_m)) == pytest.approx(munich_model_m)


def test_arrays_round_trip_and_unstated_datum_goes_through_the_geoid() -> None:
    heights = model_heights(0)
    lat, lon = np.array([48.14, 53.55, 50.94]), np.array([11.58, 9.99, 6.96])
    model_m = np.array([519.0, 6.0, 53.0])
    h_m = heights.ellipsoidal_height_m(lat, lon, model_m)
    assert np.all(h_m - model_m > 35.0) and np.all(h_m - model_m < 50.0)
    np.testing.assert_allclose(heights.model_height_m(lat, lon, h_m), model_m, atol=1e-9)
    assert heights.through_geoid and "no vertical CRS stated" in heights.description


@pytest.mark.parametrize("vertical_srid", [4979, 4937])
def test_ellipsoidal_model_heights_are_not_converted(vertical_srid: int) -> None:
    heights = model_heights(vertical_srid)
    assert not heights.through_geoid and heights.accuracy_m == 0.0
    assert float(heights.model_height_m(48.14, 11.58, 560.0)) == 560.0


def test_egm96_heights_are_exact_to_the_grid() -> None:
    heights = model_heights(5773)
    assert heights.accuracy_m <= 0.1
    assert float(heights.model_height_m(0.0, 0.0, 17.16)) == pytest.approx(0.0, abs=0.05)
