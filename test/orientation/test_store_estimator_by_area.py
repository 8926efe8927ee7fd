"""The position estimator reads the buildings from the store by area: a far building is not read
until the user comes near it, and what is read answers as reading every building does (the
same estimates, bit for bit, on a walk from one building into another)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyproj
import pytest
from shapely.geometry.base import BaseGeometry

from cityar_import.importer import import_files
from cityar_store.city_store import CityStore
from cityar_store.errors import StoreError
from cityar_testing.shifted_citygml import shifted_copy
from cityar_testing.walk_scenario import WalkResult, run_walk
from cityar_tracker.position.position_estimator import PositionConfig
from cityar_tracker.position.store_estimator import (
    PositionEstimatorByArea,
    read_floor_plan,
)

LOD4 = "lod4_building_v2.gml"
SHIFT_X_M = 150.0
RADIUS_M = 30.0
MARGIN_M = 10.0
# Out of the near building's east door, east along its north side, into the far one's east
# door and round its room (the LOD4 sample: room x 9..16.9, y 8..11; east door x 16.9, y 9..10).
ROUTE = [[24.0, 9.5], [24.0, 20.0], [24.0 + SHIFT_X_M, 20.0], [24.0 + SHIFT_X_M, 9.5],
         [15.0 + SHIFT_X_M, 9.5], [9.0 + SHIFT_X_M, 9.5], [9.0 + SHIFT_X_M, 8.2]]  # fmt: skip


class RecordingEstimator(PositionEstimatorByArea):
    """Records the buildings of every plan it is given."""

    def replace_plan(self, footprints: list[tuple[str, BaseGeometry]], walls_xy_m) -> None:
        self.reads.append([building for building, _ in footprints])
        super().replace_plan(footprints, walls_xy_m)

    reads: list[list[str]]


@pytest.fixture(scope="module")
def two_buildings_db(tmp_path_factory: pytest.TempPathFactory, sample_citygml: Path) -> Path:
    folder = tmp_path_factory.mktemp("plan_by_area")
    far = shifted_copy(sample_citygml / LOD4, folder / "far.gml", SHIFT_X_M)
    db = folder / "city.sqlite"
    import_files([sample_citygml / LOD4, far], db, progress=False)
    return db


def _walk(store: CityStore, radius_m: float, margin_m: float) -> tuple[WalkResult, list]:
    estimator = RecordingEstimator(
        store, PositionConfig(), np.random.default_rng(5), radius_m, margin_m
    )
    estimator.reads = []
    every = read_floor_plan(store, np.zeros(2), 10_000.0)

    def room_at(x: float, y: float) -> str | None:
        try:
            room = store.decide((x, y, 1.6), in_map_frame=True).room
        except StoreError:
            return None
        return room.gml_id if room is not None else None

    origin = store.origin_model_m
    lon, lat = pyproj.Transformer.from_crs(25832, 4326, always_xy=True).transform(*origin[:2])
    result = run_walk(
        ROUTE,
        every.footprints,
        every.walls_xy_m,
        room_at,
        seed=4,
        origin_crs_m=origin,
        lat_lon_deg=(lat, lon),
        estimator=estimator,
    )
    return result, estimator.reads


def test_a_far_building_is_read_once_the_user_comes_near(two_buildings_db: Path) -> None:
    with CityStore(two_buildings_db) as store:
        near_id, far_id = store.buildings_near(0.0, 0.0, 10_000.0)
        assert far_id.startswith("far_")
        by_area, reads = _walk(store, RADIUS_M, MARGIN_M)
        everything, every_read = _walk(store, 10_000.0, 10_000.0)
    assert every_read == [[near_id, far_id]]
    # Read at the first fix with the near building only, then again as the user walks east,
    # the far one first when the user is near it, and in the end alone.
    assert reads[0] == [near_id] and reads[-1] == [far_id]
    first_far = next(k for k, r in enumerate(reads) if far_id in r)
    assert first_far > 0 and len(reads) >= 4
    assert all(len(r) <= 1 for r in reads)  # never both: 150 m apart, 80 m read
    # The same estimates as with every building read, to the bit.
    assert len(by_area.estimates) == len(everything.estimates) > 100
    for a, b in zip(by_area.estimates, everything.estimates, strict=True):
        assert (a.stamp_ns, a.source, a.building_id, a.room_id) == (
            b.stamp_ns,
            b.source,
            b.building_id,
            b.room_id,
        )
        np.testing.assert_array_equal(a.position_map_m, b.position_map_m)
        np.testing.assert_array_equal(a.covariance_m2, b.covariance_m2)
    # The walk ends in the far building's room, found by dead reckoning.
    last = by_area.estimates[-1]
    assert last.source == "pdr" and last.building_id == far_id and last.room_id is not None


def test_the_plan_read_around_a_point_holds_the_buildings_and_doors_there(
    two_buildings_db: Path,
) -> None:
    with CityStore(two_buildings_db) as store:
        near_id, far_id = store.buildings_near(0.0, 0.0, 10_000.0)
        near = read_floor_plan(store, np.array([12.0, 9.5]), 40.0)
        far = read_floor_plan(store, np.array([12.0 + SHIFT_X_M, 9.5]), 40.0)
        nowhere = read_floor_plan(store, np.array([12.0, 500.0]), 40.0)
    assert [b for b, _ in near.footprints] == [near_id] and near.n_doors == 2
    assert [b for b, _ in far.footprints] == [far_id] and far.n_doors == 2
    np.testing.assert_allclose(far.walls_xy_m[..., 0] - SHIFT_X_M, near.walls_xy_m[..., 0])
    assert nowhere.footprints == [] and nowhere.walls_xy_m.shape == (0, 2, 2)
    assert near.covers(np.array([[12.0 + MARGIN_M, 9.5]]), 40.0 - MARGIN_M)
    assert not near.covers(np.array([[12.0 + MARGIN_M + 0.1, 9.5]]), 40.0 - MARGIN_M)
