"""The LOD choice of the typical query that returns geometry (Q4), in the store and on the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cityar_import.importer import import_files
from cityar_store.city_store import CityStore
from cityar_store.errors import StoreError

NS = (
    'xmlns:core="http://www.opengis.net/citygml/2.0" '
    'xmlns:bldg="http://www.opengis.net/citygml/building/2.0" '
    'xmlns:gml="http://www.opengis.net/gml"'
)
HEIGHT_M = 7.5


def _wall(gml_id: str, lod: int, x0: float, n_polygons: int) -> str:
    polygons = "".join(
        "<gml:surfaceMember><gml:Polygon><gml:exterior><gml:LinearRing><gml:posList>"
        + " ".join(
            f"{280000 + x0 + i + dx} 5657000 {50 + dz}"
            for dx, dz in ((0, 0), (1, 0), (1, 1), (0, 1), (0, 0))
        )
        + "</gml:posList></gml:LinearRing></gml:exterior></gml:Polygon></gml:surfaceMember>"
        for i in range(n_polygons)
    )
    return (
        f'<bldg:boundedBy><bldg:WallSurface gml:id="{gml_id}"><bldg:lod{lod}MultiSurface>'
        f'<gml:MultiSurface srsName="EPSG:25832">{polygons}</gml:MultiSurface>'
        f"</bldg:lod{lod}MultiSurface></bldg:WallSurface></bldg:boundedBy>"
    )


@pytest.fixture(scope="module")
def two_lod_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Building A: walls at LOD2 (2 polygons) and LOD3 (3 polygons); building B: LOD2 only (1);
    both of the same measured height."""
    folder = tmp_path_factory.mktemp("q4_lod")
    buildings = {
        "A": _wall("a2", 2, 0, 2) + _wall("a3", 3, 0, 3),
        "B": _wall("b2", 2, 20, 1),
    }
    members = "".join(
        f'<core:cityObjectMember><bldg:Building gml:id="{name}">'
        f'<bldg:measuredHeight uom="m">{HEIGHT_M}</bldg:measuredHeight>{walls}'
        "</bldg:Building></core:cityObjectMember>"
        for name, walls in buildings.items()
    )
    src = folder / "two_lods.gml"
    src.write_text(f'<?xml version="1.0"?><core:CityModel {NS}>{members}</core:CityModel>')
    db = folder / "two_lods.sqlite"
    import_files([src], db, progress=False)
    return db


def _surfaces(rows: list[tuple]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for _, _, surface, _ in rows:
        counts[surface] = counts.get(surface, 0) + 1
    return counts


def test_q4_takes_each_building_at_its_highest_lod_up_to_the_choice(two_lod_db: Path) -> None:
    with CityStore(two_lod_db) as store:
        highest = store.surface_polygons_of_buildings_with_height(HEIGHT_M)
        lod3 = store.surface_polygons_of_buildings_with_height(HEIGHT_M, max_lod=3)
        lod2 = store.surface_polygons_of_buildings_with_height(HEIGHT_M, max_lod=2)
        lod1 = store.surface_polygons_of_buildings_with_height(HEIGHT_M, max_lod=1)
        with pytest.raises(StoreError, match="LOD 5"):
            store.surface_polygons_of_buildings_with_height(HEIGHT_M, max_lod=5)
    assert _surfaces(highest) == _surfaces(lod3) == {"a3": 3, "b2": 1}
    assert _surfaces(lod2) == {"a2": 2, "b2": 1}
    assert lod1 == []
    assert [r[0] for r in highest] == sorted(r[0] for r in highest)


def _cityar(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cityar_tracker.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_cityar_query_lod_option(two_lod_db: Path) -> None:
    default = _cityar("query", str(two_lod_db), "Q4", str(HEIGHT_M), "--json")
    assert default.returncode == 0, default.stderr
    out = json.loads(default.stdout)
    assert (out["n"], out["lod"]) == (4, "highest")
    lod2 = _cityar("query", str(two_lod_db), "Q4", str(HEIGHT_M), "--lod", "2", "--json")
    assert lod2.returncode == 0, lod2.stderr
    out = json.loads(lod2.stdout)
    assert (out["n"], out["lod"]) == (3, 2)
    assert {row[2] for row in out["results"]} == {"a2", "b2"}
    text = _cityar("query", str(two_lod_db), "Q4", str(HEIGHT_M), "--lod", "3")
    assert text.returncode == 0 and "4 rows (LOD 3)" in text.stderr
    no_geometry = _cityar("query", str(two_lod_db), "Q1", "--lod", "2")
    assert no_geometry.returncode == 2 and "Q1 returns no geometry" in no_geometry.stderr
    bad = _cityar("query", str(two_lod_db), "Q4", str(HEIGHT_M), "--lod", "7")
    assert bad.returncode == 2 and "invalid choice" in bad.stderr
