"""The position node's plan read by area gives the same answers from PostGIS as from SpatiaLite:
the buildings near a point, their footprints, walls with the doors cut out."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely

from cityar_import.importer import import_files
from cityar_import.postgis_import import import_into_postgis
from cityar_store.city_store import open_store
from cityar_testing.postgres_cluster import PostgisCluster
from cityar_testing.shifted_citygml import shifted_copy
from cityar_tracker.position.store_estimator import read_floor_plan

LOD4 = "lod4_building_v2.gml"
SHIFT_X_M = 150.0


@pytest.fixture(scope="module")
def both_backends(
    tmp_path_factory: pytest.TempPathFactory, sample_citygml: Path, postgis: PostgisCluster
) -> tuple[str, str]:
    folder = tmp_path_factory.mktemp("plan_backends")
    files = [
        sample_citygml / LOD4,
        shifted_copy(sample_citygml / LOD4, folder / "far.gml", SHIFT_X_M),
    ]
    lite = folder / "city.sqlite"
    import_files(files, lite, progress=False)
    url = postgis.new_database("plan")
    import_into_postgis(files, url, progress=False)
    return str(lite), url


@pytest.mark.parametrize(
    ("x_m", "y_m", "reach_m"),
    [(12.0, 9.5, 40.0), (12.0 + SHIFT_X_M, 9.5, 40.0), (80.0, 9.5, 100.0), (12.0, 500.0, 40.0)],
)
def test_the_plan_by_area_is_the_same_on_both_backends(
    both_backends: tuple[str, str], x_m: float, y_m: float, reach_m: float
) -> None:
    lite, url = both_backends
    with open_store(lite) as a, open_store(url) as b:
        assert a.buildings_near(x_m, y_m, reach_m) == b.buildings_near(x_m, y_m, reach_m)
        plan_a = read_floor_plan(a, np.array([x_m, y_m]), reach_m)
        plan_b = read_floor_plan(b, np.array([x_m, y_m]), reach_m)
    assert [f[0] for f in plan_a.footprints] == [f[0] for f in plan_b.footprints]
    for (_, fa), (_, fb) in zip(plan_a.footprints, plan_b.footprints, strict=True):
        assert shapely.equals_exact(fa, fb, 1e-9)
    assert plan_a.n_doors == plan_b.n_doors
    # PostgreSQL may return a building's wall polygons in another order.
    walls_a = sorted(map(tuple, plan_a.walls_xy_m.reshape(-1, 4).tolist()))
    walls_b = sorted(map(tuple, plan_b.walls_xy_m.reshape(-1, 4).tolist()))
    np.testing.assert_allclose(walls_a, walls_b, atol=1e-9, rtol=0)
    expected = {(12.0, 9.5): 1, (12.0 + SHIFT_X_M, 9.5): 1, (80.0, 9.5): 2, (12.0, 500.0): 0}
    assert len(plan_a.footprints) == expected[(x_m, y_m)]
