"""GNSS side of the position core: projection, the thesis's gating, location strategy, height."""

from __future__ import annotations

import math

import numpy as np
import pyproj
import shapely

from cityar_tracker.position.position_estimator import (
    GnssFix,
    PositionConfig,
    PositionEstimator,
    is_better_location,
)

CRS = "EPSG:25832"
ORIGIN = np.array([294000.0, 5628000.0, 180.0])
TO_WGS84 = pyproj.Transformer.from_crs(CRS, "EPSG:4326", always_xy=True)


def fix_at(t_s: float, x_map: float, y_map: float, std: float = 3.0, sats: int | None = 8):
    lon, lat = TO_WGS84.transform(x_map + ORIGIN[0], y_map + ORIGIN[1])
    return GnssFix(int(t_s * 1e9), lat, lon, 999.0, std, sats)


def estimator(**kw) -> PositionEstimator:
    footprints = [("house", shapely.box(20.0, 20.0, 40.0, 40.0))]
    return PositionEstimator(
        CRS,
        ORIGIN,
        lambda x, y: 0.1 * x,  # a slope: height must come from here, not from GNSS
        footprints,
        np.zeros((0, 2, 2)),
        config=PositionConfig(**kw),
    )


def test_first_ten_fixes_dropped_then_averaged_with_terrain_height():
    est = estimator()
    rng = np.random.default_rng(0)
    outs = []
    for k in range(20):
        e = est.on_fix(fix_at(k, 5.0 + rng.normal(0, 1), 5.0 + rng.normal(0, 1)))
        outs.append(e)
    assert all(e is None for e in outs[:10])
    last = outs[-1]
    assert last is not None and last.source == "gnss" and not last.indoor
    np.testing.assert_allclose(last.position_map_m[:2], [5.0, 5.0], atol=1.0)
    assert math.isclose(last.position_map_m[2], 0.1 * last.position_map_m[0] + 1.6)
    assert last.covariance_m2[0, 0] > 1.0 and last.covariance_m2[2, 2] < 1.0


def test_fixes_with_too_few_satellites_or_no_fix_do_not_count():
    est = estimator(skip_first_fixes=2)
    assert est.on_fix(fix_at(0, 0, 0, sats=3)) is None
    assert est.on_fix(GnssFix(1, 50.0, 7.0, 0.0, 3.0, None, has_fix=False)) is None
    assert est.on_fix(fix_at(2, 0, 0, sats=None)) is None  # good, first skipped
    assert est.on_fix(fix_at(3, 0, 0, sats=4)) is None  # good, second skipped
    assert est.on_fix(fix_at(4, 0, 0, sats=4)) is not None


def test_location_strategy_newer_or_more_accurate_wins():
    c = PositionConfig()
    old = fix_at(0, 0, 0, std=5.0)
    assert is_better_location(fix_at(1, 0, 0), 5.0, old, 5.0, c)  # newer, as accurate
    assert is_better_location(fix_at(1, 0, 0), 150.0, old, 5.0, c)  # newer, not much worse
    assert not is_better_location(fix_at(1, 0, 0), 300.0, old, 5.0, c)  # much less accurate
    assert is_better_location(fix_at(200, 0, 0), 300.0, old, 5.0, c)  # significantly newer
    assert not is_better_location(fix_at(0, 0, 0), 5.0, old, 5.0, c)  # same age, no better
    assert is_better_location(fix_at(-1, 0, 0), 2.0, old, 5.0, c)  # older but more accurate
    assert not is_better_location(fix_at(-200, 0, 0), 1.0, old, 5.0, c)


def test_a_position_well_inside_a_footprint_switches_to_dead_reckoning():
    est = estimator(skip_first_fixes=0, average_fixes=1)
    e = est.on_fix(fix_at(0, 30.0, 30.0, std=2.0))
    assert e is not None and e.source == "pdr" and e.building_id == "house"
    assert est.mode == "pdr"
    # Fixes inside the building are ignored; three good ones outside bring GNSS back.
    assert est.on_fix(fix_at(1, 30.0, 31.0)) is None
    outs = [est.on_fix(fix_at(2 + k, 0.0, 0.0)) for k in range(3)]
    assert outs[:2] == [None, None] and outs[2] is not None and outs[2].source == "gnss"
