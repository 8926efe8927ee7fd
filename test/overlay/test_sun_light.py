"""Sun direction in map from position and time (astral + pyproj)."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pyproj
import pytest

from cityar_render.errors import RenderError
from cityar_render.sun_light import grid_bearing_rad, sun_light, sun_light_at_map_position

AACHEN_LAT, AACHEN_LON = 50.7753, 6.0839
UTM32 = 25832


def _ns(when: dt.datetime) -> int:
    return int(when.timestamp() * 1e9)


def test_noon_sun_is_high_in_the_south() -> None:
    light = sun_light(
        AACHEN_LAT, AACHEN_LON, _ns(dt.datetime(2019, 6, 21, 11, 36, tzinfo=dt.UTC)), UTM32
    )
    assert np.linalg.norm(light.direction_map) == pytest.approx(1.0)
    assert 60.0 < light.elevation_deg < 64.0  # 90 - 50.8 + 23.4
    assert light.direction_map[1] < -0.4 and abs(light.direction_map[0]) < 0.05
    assert light.diffuse > 0.0


def test_night_turns_the_sun_light_off() -> None:
    light = sun_light(
        AACHEN_LAT, AACHEN_LON, _ns(dt.datetime(2019, 12, 21, 23, 0, tzinfo=dt.UTC)), UTM32
    )
    assert light.elevation_deg < 0.0 and light.direction_map[2] < 0.0
    assert light.diffuse == 0.0 and light.ambient > 0.0


def test_grid_bearing_applies_the_meridian_convergence() -> None:
    # West of UTM zone 32's central meridian grid north lies west of true north: a true azimuth
    # has a larger grid bearing; PROJ's factor gives the same angle with its own sign.
    convergence_deg = (
        pyproj.Proj(f"EPSG:{UTM32}").get_factors(AACHEN_LON, AACHEN_LAT).meridian_convergence
    )
    for azimuth_deg in (0.0, 90.0, 200.0):
        bearing_deg = np.degrees(grid_bearing_rad(AACHEN_LAT, AACHEN_LON, azimuth_deg, UTM32))
        assert (bearing_deg - azimuth_deg + 180.0) % 360.0 - 180.0 == pytest.approx(
            -convergence_deg, abs=1e-3
        )


def test_map_position_goes_through_the_origin() -> None:
    to_utm = pyproj.Transformer.from_crs(4326, UTM32, always_xy=True)
    e, n = to_utm.transform(AACHEN_LON, AACHEN_LAT)
    origin = np.array([e - 12.0, n + 30.0, 170.0])
    stamp = _ns(dt.datetime(2019, 3, 1, 9, 0, tzinfo=dt.UTC))
    via_map = sun_light_at_map_position(np.array([12.0, -30.0, 1.5]), origin, UTM32, stamp)
    direct = sun_light(AACHEN_LAT, AACHEN_LON, stamp, UTM32)
    np.testing.assert_allclose(via_map.direction_map, direct.direction_map, atol=1e-6)


def test_unknown_crs_is_a_render_error() -> None:
    with pytest.raises(RenderError, match="EPSG:999999"):
        sun_light(AACHEN_LAT, AACHEN_LON, 0, 999999)
