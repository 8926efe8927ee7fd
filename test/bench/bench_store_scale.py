"""The store at city scale: ≥ 10 M polygons (``BENCH_SCALE_POLYGONS``, default 10,000,000) made
from the shared NRW LOD2 tile, SpatiaLite and PostGIS side by side.

The databases are tiled at the database level, not by importing GML (16 GB of it would take
hours here): the tile is imported once, then its rows are replicated with offsets in SQL into
both backends (replicated_tiles.py says exactly how); the indices are built after the rows.
Both are cached under build/store_scale (the PostGIS cluster too; fsync off), keyed by the copy
count: delete the folder to rebuild or to free the disk.

Prints: how it was built and in how long, each database's size; the selection at radii 50, 100
and 200 m at seeded random positions over the whole extent (median, p95, worst ms); Q1–Q5
median/p95; doors near a position (what the absolute pose node reads by area); 32 concurrent
store clients (threads, each its own store) selecting at r = 100 m: p95 and calls/s. Run:
``.venv/bin/pytest test/bench/bench_store_scale.py -s -o addopts="" -p no:cacheprovider``.
"""

from __future__ import annotations

import math
import os
import shutil
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bench_store_backends import CLIENTS, _concurrent_p95_ms
from replicated_tiles import replicate_postgis, replicate_spatialite

from cityar_import.importer import import_files
from cityar_import.postgis_import import import_into_postgis
from cityar_import.postgres_server import LocalPostgres
from cityar_store.city_store import CityStore, open_store
from cityar_testing.postgres_cluster import NO_SERVER_REASON, server_available

REPO = Path(__file__).resolve().parents[2]
TILE = "LoD2_32_280_5657_1_NW.gml"
N_POLYGONS = int(os.environ.get("BENCH_SCALE_POLYGONS", "10000000"))
RUNS = int(os.environ.get("BENCH_SCALE_RUNS", "40"))
# Q1 and Q4 answer with a whole city's rows: a few runs.
LARGE_RUNS = 3
CACHE = Path(os.environ.get("BENCH_SCALE_CACHE", REPO / "build" / "store_scale"))
RADII_M = (50.0, 100.0, 200.0)


def _times_ms(fn: Callable[[Any], Any], args: list[Any], runs: int) -> list[float]:
    fn(args[0])
    out = []
    for k in range(runs):
        t0 = time.perf_counter()
        fn(args[k % len(args)])
        out.append(1000.0 * (time.perf_counter() - t0))
    return out


def _stats(times: list[float]) -> tuple[float, float, float]:
    return statistics.median(times), float(np.percentile(times, 95)), max(times)


def _build_spatialite(tile_db: Path, copies: int) -> tuple[Path, float]:
    db = CACHE / f"scale_{copies}.sqlite"
    if db.exists():
        return db, 0.0
    t0 = time.perf_counter()
    replicate_spatialite(tile_db, db, copies)
    return db, time.perf_counter() - t0


def _build_postgis(server: LocalPostgres, tile: Path, copies: int) -> tuple[str, float]:
    import psycopg

    name = f"scale_{copies}"
    admin = server.url.rsplit("/", 1)[0]
    url = f"{admin}/{name}"
    done = CACHE / f"{name}.postgis-done"
    if done.exists():
        return url, 0.0
    t0 = time.perf_counter()
    with psycopg.connect(f"{admin}/postgres", autocommit=True) as conn:
        conn.execute(f"DROP DATABASE IF EXISTS {name}")
        conn.execute(f"CREATE DATABASE {name}")
    with psycopg.connect(url, autocommit=True) as conn:
        conn.execute("CREATE EXTENSION postgis")
    import_into_postgis([tile], url, replace=True, progress=False)
    replicate_postgis(url, copies)
    done.write_text("built\n")
    return url, time.perf_counter() - t0


def _size_mb(db: str) -> float:
    if not db.startswith("postgresql://"):
        return Path(db).stat().st_size / 1e6
    import psycopg

    with psycopg.connect(db) as conn:
        return conn.execute("SELECT pg_database_size(current_database())").fetchone()[0] / 1e6


def _building_positions(store: CityStore, rng: np.random.Generator) -> list[np.ndarray]:
    """1.6 m above the ground at the bbox centres of random buildings (model CRS, m)."""
    n = store._db.query("SELECT max(id) FROM buildings")[0][0]
    out = []
    while len(out) < RUNS:
        row = store._db.query(
            "SELECT min_x, min_y, min_z, max_x, max_y FROM buildings WHERE id >= ? "
            "AND min_x IS NOT NULL ORDER BY id LIMIT 1",
            (int(rng.integers(n)),),
        )
        if row:
            x0, y0, z0, x1, y1 = row[0]
            out.append(np.array([(x0 + x1) / 2, (y0 + y1) / 2, z0 + 1.6]))
    return out


def _same_as_the_tile(tile: CityStore, store: CityStore, copies: int) -> None:
    """The last copy answers a selection as the tile does at the same place in it."""
    grid = math.ceil(math.sqrt(copies))
    k = copies - 1
    shift = np.array([(k % grid) * 1000.0, (k // grid) * 1000.0, 0.0])
    for p in _building_positions(tile, np.random.default_rng(1))[:5]:
        a, b = tile.select(p, 100.0), store.select(p + shift, 100.0)
        assert (a.case, len(a.object_ids), a.polygon_count) == (
            b.case,
            len(b.object_ids),
            b.polygon_count,
        ), "a copy answers otherwise than the tile"


def _measure(store: CityStore, positions: list[np.ndarray], rng_seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(rng_seed)
    out: dict[str, Any] = {}
    for radius_m in RADII_M:
        out[f"select r={radius_m:.0f} m"] = _stats(
            _times_ms(lambda p, r=radius_m: store.select(p, r), positions, RUNS)
        )
    out["select r=100 m, bldg"] = _stats(
        _times_ms(lambda p: store.select(p, 100.0), _building_positions(store, rng), RUNS)
    )
    out["decide r=100 m"] = _stats(_times_ms(lambda p: store.decide(p, 100.0), positions, RUNS))
    n_buildings = store._db.query("SELECT count(*) FROM buildings")[0][0]
    offsets = rng.integers(n_buildings, size=RUNS)
    gml_ids = [
        store._db.query(f"SELECT gml_id FROM buildings ORDER BY id LIMIT 1 OFFSET {int(o)}")[0][0]
        for o in offsets
    ]
    name = store._db.query("SELECT name FROM buildings WHERE name IS NOT NULL LIMIT 1")
    height = store._db.query(
        "SELECT measured_height_m FROM buildings WHERE measured_height_m IS NOT NULL LIMIT 1"
    )
    models = [
        store._db.query(
            "SELECT name FROM city_models WHERE min_x <= ? AND max_x >= ? AND min_y <= ? AND "
            "max_y >= ? ORDER BY id LIMIT 1",
            (p[0], p[0], p[1], p[1]),
        )
        for p in positions
    ]
    q5 = [(m[0][0], p) for m, p in zip(models, positions, strict=True) if m]
    out["Q1 all buildings"] = _stats(_times_ms(lambda _: store.all_buildings(), [0], LARGE_RUNS))
    out["Q2 building"] = _stats(_times_ms(store.building, gml_ids, RUNS))
    out["Q3 openings of name"] = _stats(
        _times_ms(store.openings_of_building, [name[0][0] if name else ""], RUNS)
    )
    out["Q4 polygons of height"] = _stats(
        _times_ms(
            store.surface_polygons_of_buildings_with_height,
            [height[0][0] if height else 0.0],
            LARGE_RUNS,
        )
    )
    out["Q5 buildings in 200 m"] = _stats(
        _times_ms(lambda mp: store.buildings_in_radius(mp[0], mp[1], 200.0), q5, RUNS)
    )
    out["doors near (60 m)"] = _stats(
        _times_ms(lambda p: store.doors(near_map_m=store.to_map(p), radius_m=60.0), positions, RUNS)
    )
    return out


# Building the databases the first time takes most of an hour here (then they are cached).
@pytest.mark.timeout(4 * 3600)
def test_bench_store_scale(sample_citygml: Path) -> None:
    if not server_available():
        pytest.skip(NO_SERVER_REASON)
    CACHE.mkdir(parents=True, exist_ok=True)
    tile = sample_citygml / TILE
    tile_db = CACHE / "tile.sqlite"
    if not tile_db.exists():
        import_files([tile], tile_db, replace=True, progress=False)
    with open_store(tile_db) as store:
        tile_polygons = store._db.query("SELECT count(*) FROM geometries")[0][0]
    copies = math.ceil(N_POLYGONS / tile_polygons)
    print(f"\nfree disk before: {shutil.disk_usage(CACHE).free / 1e9:.1f} GB under {CACHE}")
    lite_db, lite_s = _build_spatialite(tile_db, copies)
    server = LocalPostgres(CACHE / "postgis", durable=False)
    server.start()
    try:
        url, pg_s = _build_postgis(server, tile, copies)
        figures: dict[str, dict[str, Any]] = {}
        for label, db in (("SpatiaLite", str(lite_db)), ("PostGIS", url)):
            with open_store(db) as store, open_store(tile_db) as tile_store:
                _same_as_the_tile(tile_store, store, copies)
                n_polygons = store._db.query("SELECT count(*) FROM geometries")[0][0]
                n_buildings = store._db.query("SELECT count(*) FROM buildings")[0][0]
                box = np.asarray(store.bbox_model_m, np.float64)
                ground = store._db.query(
                    "SELECT min_z FROM buildings WHERE min_z IS NOT NULL ORDER BY id LIMIT 1"
                )[0][0]
                rng = np.random.default_rng(2026)
                xy = rng.uniform(box[:2], box[3:5], size=(RUNS, 2))
                positions = [np.array([x, y, ground + 1.6]) for x, y in xy]
                figures[label] = _measure(store, positions, 7)
                figures[label]["polygons"] = (n_polygons, n_buildings)
            figures[label]["size MB"] = _size_mb(db)
            centres = positions
            figures[label]["concurrent"] = _concurrent_p95_ms(db, centres)
    finally:
        server.stop()
    n_polygons, n_buildings = figures["SpatiaLite"]["polygons"]
    assert figures["PostGIS"]["polygons"] == figures["SpatiaLite"]["polygons"]
    print(
        f"{copies} copies of {TILE} ({tile_polygons} polygons), replicated at the database "
        f"level in SQL (not imported from GML): {n_polygons:,} polygons, {n_buildings:,} "
        f"buildings; built in {lite_s:.0f} s (SpatiaLite), {pg_s:.0f} s (PostGIS) "
        "(0: cached)"
    )
    lite_mb, pg_mb = figures["SpatiaLite"]["size MB"], figures["PostGIS"]["size MB"]
    print(f"database size: SpatiaLite {lite_mb:,.0f} MB, PostGIS {pg_mb:,.0f} MB")
    print(
        f"{'ms (random positions)':<24} {'SpatiaLite median/p95/worst':>30} "
        f"{'PostGIS median/p95/worst':>30}"
    )
    for key, a in figures["SpatiaLite"].items():
        if not key[0].isupper() or key in ("size MB",):
            continue
        b = figures["PostGIS"][key]
        print(
            f"{key:<24} {a[0]:9.2f} / {a[1]:8.2f} / {a[2]:8.2f}"
            f" {b[0]:9.2f} / {b[1]:8.2f} / {b[2]:8.2f}"
        )
    for key in ("select r=50 m", "select r=100 m", "select r=200 m", "select r=100 m, bldg",
                "decide r=100 m", "doors near (60 m)"):  # fmt: skip
        a, b = figures["SpatiaLite"][key], figures["PostGIS"][key]
        print(
            f"{key:<24} {a[0]:9.2f} / {a[1]:8.2f} / {a[2]:8.2f}"
            f" {b[0]:9.2f} / {b[1]:8.2f} / {b[2]:8.2f}"
        )
    for label, f in figures.items():
        p95, rate = f["concurrent"]
        print(f"{label:>10}: {CLIENTS} concurrent clients, select r=100 m: p95 {p95:.1f} ms, "
              f"{rate:.0f} calls/s")  # fmt: skip
    print(f"free disk after: {shutil.disk_usage(CACHE).free / 1e9:.1f} GB")
