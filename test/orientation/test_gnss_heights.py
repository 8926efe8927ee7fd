"""Ellipsoidal GNSS heights: the simulator writes them as phones do, the position core converts
them back into the model's heights where it has no terrain."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cityar_import.geoid_heights import geoid_undulation_m
from cityar_sim.phone_sensors import Trajectory, simulate_gnss
from cityar_tracker.errors import TrackerError
from cityar_tracker.position.position_estimator import (
    GnssFix,
    PositionConfig,
    PositionEstimator,
    gnss_heights,
)

CRS = "EPSG:25832"
ORIGIN = np.array([294000.0, 5628000.0, 180.0])  # near Cologne, heights in DHHN2016
DHHN2016 = 7837


def _trajectory(height_map_m: float) -> Trajectory:
    t = np.arange(0.0, 30.0, 1.0 / 200.0)
    pos = np.stack([0.5 * t, np.zeros_like(t), np.full_like(t, height_map_m)], axis=1)
    return Trajectory(t, pos, np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1)))


def _estimate_z(fixes, **estimator_kw) -> float:
    est = PositionEstimator(
        CRS, ORIGIN, None, [], np.zeros((0, 2, 2)), config=PositionConfig(), **estimator_kw
    )
    outs = [est.on_fix(f) for f in fixes]
    last = [o for o in outs if o is not None][-1]
    return float(last.position_map_m[2])


def _fixes(samples) -> list[GnssFix]:
    return [
        GnssFix(int(s), la, lo, al, 3.0, 9)
        for s, la, lo, al in zip(
            samples.stamp_ns, samples.lat_deg, samples.lon_deg, samples.alt_m, strict=True
        )
    ]


def test_simulated_fixes_are_ellipsoidal_model_height_plus_undulation() -> None:
    gnss = simulate_gnss(
        _trajectory(2.0), np.random.default_rng(0), CRS, ORIGIN, ideal=True, vertical_srid=DHHN2016
    )
    undulation_m = geoid_undulation_m(gnss.lat_deg, gnss.lon_deg)
    assert np.all((undulation_m > 40.0) & (undulation_m < 52.0))  # Germany: 36..50 m
    np.testing.assert_allclose(gnss.alt_m, ORIGIN[2] + 2.0 + undulation_m, atol=1e-9)


def test_without_terrain_the_height_comes_back_in_model_heights() -> None:
    gnss = simulate_gnss(
        _trajectory(2.0), np.random.default_rng(0), CRS, ORIGIN, ideal=True, vertical_srid=DHHN2016
    )
    z_m = _estimate_z(_fixes(gnss), heights=gnss_heights(DHHN2016))
    assert z_m == pytest.approx(2.0, abs=1e-6)


def test_noisy_heights_are_averaged_to_metres() -> None:
    gnss = simulate_gnss(
        _trajectory(2.0), np.random.default_rng(4), CRS, ORIGIN, vertical_srid=DHHN2016
    )
    z_m = _estimate_z(_fixes(gnss), heights=gnss_heights(DHHN2016))
    assert abs(z_m - 2.0) < 10.0  # a receiver's vertical error, not the 47 m of the geoid


def test_fixes_without_altitude_fall_back_to_the_body_height() -> None:
    gnss = simulate_gnss(_trajectory(2.0), np.random.default_rng(0), CRS, ORIGIN, ideal=True)
    fixes = [GnssFix(f.stamp_ns, f.lat_deg, f.lon_deg, math.nan, 3.0, 9) for f in _fixes(gnss)]
    assert _estimate_z(fixes, heights=gnss_heights(0)) == pytest.approx(1.6)


def test_no_terrain_and_no_geoid_is_refused() -> None:
    with pytest.raises(TrackerError, match="geoid"):
        PositionEstimator(CRS, ORIGIN, None, [], np.zeros((0, 2, 2)))
