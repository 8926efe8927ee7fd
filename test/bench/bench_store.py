"""City store benchmark on a ≥ 1 M-object database (thesis 5.2.1, Tables 5.4/5.5).

The database is the shared NRW LOD2 tile plus the LOD4 building, imported once, then tiled: every
row of every table copied with offset ids, suffixed gml:ids, translated coordinates (bboxes,
SpatiaLite geometries, map-frame triangle BLOBs) until it holds ≥ 1 M objects. Tile k's
measured heights are raised by k cm (so Q4 matches about one tile, as real heights vary) and its
city-model and building names get the suffix ``~tK``. Built once into /tmp and reused.

Run: ``.venv/bin/pytest test/bench/bench_store.py -s -o addopts=""``.
"""

from __future__ import annotations

import json
import shutil
import sqlite3
import statistics
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import pytest

from cityar_store.city_store import CityStore, connect_read_only

BENCH_DIR = Path("/tmp/cityar_bench")
MIN_OBJECTS = 1_000_000
FILES = ("LoD2_32_280_5657_1_NW.gml", "lod4_building_v2.gml")
# Tile spacing (m): the NRW buildings span about 157 m × 613 m, so tiles make a continuous district.
TILE_DX_M, TILE_DY_M = 170.0, 630.0
TILED_VERSION = 2

_ID_COLUMNS = {
    "id",
    "parent_id",
    "city_model_id",
    "building_id",
    "building_part_id",
    "room_id",
    "object_id",
    "relief_id",
    "copy_of",
    "owner_id",
    "geometry_id",
    "material_id",
    "texture_id",
    "appearance_id",
}
_TEXT_ID_COLUMNS = {
    "gml_id",
    "parent_gml_id",
    "object_gml_id",
    "target_gml_id",
    "aggregate_gml_id",
    "ring_gml_id",
}
_X_COLUMNS = {"min_x", "max_x", "x_map_m", "x0_map_m", "x1_map_m", "x2_map_m"}
_Y_COLUMNS = {"min_y", "max_y", "y_map_m", "y0_map_m", "y1_map_m", "y2_map_m"}
_SKIPPED_TABLES = {"metadata", "source_files", "import_messages"}


def _offset_vertices(blob: bytes | None, dx: float, dy: float) -> bytes | None:
    if blob is None:
        return None
    v = np.frombuffer(blob, np.float32).reshape(-1, 3).copy()
    v[:, 0] += np.float32(dx)
    v[:, 1] += np.float32(dy)
    return v.tobytes()


def _import_base(shared: Path, base: Path) -> None:
    cityar = Path(sys.executable).parent / "cityar"
    if base.exists():
        base.unlink()
    cmd = [str(cityar), "import", *(str(shared / f) for f in FILES), "--db", str(base)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"import failed: {done.stderr[-2000:]}")


def _tables() -> list[str]:
    from cityar_import.schema import OBJECT_TABLES

    return [
        *OBJECT_TABLES,
        "objects",
        "object_bbox_rtree",
        "geometries",
        "geometry_members",
        "geometry_refs",
        "render_triangles",
        "appearances",
        "appearance_targets",
        "terrain_points",
        "terrain_triangles",
    ]


def _copy_expressions(conn: sqlite3.Connection, table: str) -> tuple[list[str], list[str]]:
    columns = [r[1] for r in conn.execute(f"PRAGMA main.table_info({table})").fetchall()]
    geometry = {
        r[0]
        for r in conn.execute(
            "SELECT f_geometry_column FROM geometry_columns WHERE f_table_name = ?", (table,)
        ).fetchall()
    }
    exprs = []
    for c in columns:
        if c in _ID_COLUMNS:
            exprs.append(f"{c} + :id_offset")
        elif c in _TEXT_ID_COLUMNS:
            exprs.append(f"{c} || :suffix")
        elif c in _X_COLUMNS:
            exprs.append(f"{c} + :dx")
        elif c in _Y_COLUMNS:
            exprs.append(f"{c} + :dy")
        elif c in geometry:
            exprs.append(f"ST_Translate({c}, :dx, :dy, 0)")
        elif c == "vertices_map":
            exprs.append("offset_vertices(vertices_map, :dx, :dy)")
        elif c == "measured_height_m":
            exprs.append(f"{c} + :height_offset")
        elif c == "name" and table in ("city_models", "buildings"):
            exprs.append(f"{c} || :suffix")
        else:
            exprs.append(c)
    return columns, exprs


def build_tiled(shared: Path) -> tuple[Path, dict[str, Any]]:
    """The ≥ 1 M-object database (built once, reused) and facts about its base tile."""
    BENCH_DIR.mkdir(parents=True, exist_ok=True)
    base = BENCH_DIR / "store_base.sqlite"
    tiled = BENCH_DIR / f"store_tiled_v{TILED_VERSION}.sqlite"
    if tiled.exists():
        conn = sqlite3.connect(tiled)
        row = conn.execute("SELECT value FROM metadata WHERE key = 'bench_tiles'").fetchone()
        conn.close()
        if row:
            return tiled, json.loads(row[0])
        tiled.unlink()
    if not base.exists():
        _import_base(shared, base)
    work = tiled.with_suffix(".partial")
    shutil.copyfile(base, work)
    conn = sqlite3.connect(work)
    conn.enable_load_extension(True)
    conn.load_extension("mod_spatialite")
    conn.create_function("offset_vertices", 3, _offset_vertices, deterministic=True)
    conn.execute("PRAGMA journal_mode = OFF")
    conn.execute("PRAGMA synchronous = OFF")
    n_base = conn.execute("SELECT count(*) FROM objects").fetchone()[0]
    stride = 1 + max(
        conn.execute(f"SELECT coalesce(max(id), 0) FROM {t}").fetchone()[0]
        for t in (
            "objects",
            "geometries",
            "geometry_refs",
            "appearances",
            "terrain_points",
            "terrain_triangles",
        )
    )
    n_tiles = -(-MIN_OBJECTS // n_base)
    side = int(np.ceil(np.sqrt(n_tiles)))
    plans = {t: _copy_expressions(conn, t) for t in _tables()}
    last_base_rowid = {
        t: conn.execute(f"SELECT coalesce(max(rowid), 0) FROM {t}").fetchone()[0] for t in plans
    }
    t0 = time.perf_counter()
    tiles = [(i, j) for j in range(side) for i in range(side)][:n_tiles]
    for k, (i, j) in enumerate(tiles[1:], start=1):
        params = {
            "id_offset": k * stride,
            "suffix": f"~t{k}",
            "dx": i * TILE_DX_M,
            "dy": j * TILE_DY_M,
            "height_offset": 0.01 * k,
        }
        for table, (columns, exprs) in plans.items():
            conn.execute(
                f"INSERT INTO {table} ({', '.join(columns)}) SELECT {', '.join(exprs)} "
                f"FROM {table} WHERE rowid <= :last",
                {**params, "last": last_base_rowid[table]},
            )
        conn.commit()
    k = len(tiles) - 1
    facts = {
        "tiles": k + 1,
        "base_objects": n_base,
        "stride": stride,
        "build_s": time.perf_counter() - t0,
    }
    # Fresh planner statistics, as after a real import of this size.
    conn.execute("ANALYZE")
    conn.execute(
        "INSERT OR REPLACE INTO metadata(key, value) VALUES ('bench_tiles', ?)",
        (json.dumps(facts),),
    )
    conn.commit()
    conn.close()
    work.rename(tiled)
    return tiled, facts


def _median_ms(fn: Callable[[], Any], runs: int) -> tuple[float, float, float, Any, float]:
    """Over ``runs`` after one warm-up: median wall ms, best wall ms, median CPU ms of this
    process; the last result; peak traced MiB of one more run. Best wall and CPU time are the
    figures other load on a shared 2-core machine disturbs least."""
    result = fn()
    walls, cpus = [], []
    for _ in range(runs):
        c0, t0 = time.process_time(), time.perf_counter()
        result = fn()
        walls.append(1000.0 * (time.perf_counter() - t0))
        cpus.append(1000.0 * (time.process_time() - c0))
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return statistics.median(walls), min(walls), statistics.median(cpus), result, peak / 2**20


@pytest.mark.timeout(3600)
def test_bench_store(sample_citygml: Path) -> None:
    t0 = time.perf_counter()
    db, facts = build_tiled(sample_citygml)
    print(
        f"\ntiled DB {db} ({db.stat().st_size / 2**20:.0f} MiB), facts {facts}, "
        f"ready in {time.perf_counter() - t0:.1f} s"
    )
    mid = facts["tiles"] // 2
    conn = connect_read_only(db)
    with CityStore(db) as store:
        n_objects = conn.execute("SELECT count(*) FROM objects").fetchone()[0]
        n_polygons = conn.execute("SELECT count(*) FROM geometries").fetchone()[0]
        n_buildings = conn.execute("SELECT count(*) FROM buildings").fetchone()[0]
        assert n_objects >= MIN_OBJECTS
        print(f"objects {n_objects:,}  polygons {n_polygons:,}  buildings {n_buildings:,}")
        rng = np.random.default_rng(5)
        ids = [r[0] for r in conn.execute("SELECT gml_id FROM buildings").fetchall()]
        nrw_model = conn.execute(
            "SELECT name FROM city_models WHERE name LIKE ?", (f"LoD2%~t{mid}",)
        ).fetchone()[0]
        lod4 = conn.execute(
            "SELECT name FROM buildings WHERE name LIKE ?", (f"Example Building LOD4~t{mid}",)
        ).fetchone()[0]
        height = conn.execute(
            "SELECT measured_height_m FROM buildings WHERE measured_height_m IS NOT NULL "
            "LIMIT 1 OFFSET ?",
            (n_buildings // 2,),
        ).fetchone()[0]
        inside = _lod2_interior_points(store, conn, 2, mid)
        room_point = _room_point(conn, mid)
        outside = _outside_point(store, conn, mid)
        rows: list[tuple[str, str, float, float, float, str, float]] = []

        def q(name: str, what: str, fn: Callable[[], Any], runs: int) -> None:
            ms, best, cpu, result, mib = _median_ms(fn, runs)
            n = 1 if isinstance(result, dict) else len(result)
            rows.append((name, what, ms, best, cpu, f"{n} rows", mib))

        def s(name: str, what: str, position: np.ndarray, radius: float, runs: int) -> Any:
            ms, best, cpu, scene, mib = _median_ms(
                lambda: store.select(position, radius_m=radius), runs
            )
            result = (
                f"{scene.polygon_count} polygons, {len(scene.object_ids)} objects, "
                f"{scene.triangle_count} triangles, {len(scene.batches)} batches"
            )
            rows.append(
                (name, f"{what} [{scene.case}] r={radius:.0f} m", ms, best, cpu, result, mib)
            )
            return scene

        q("Q1", "all buildings", store.all_buildings, 5)
        picks = iter(rng.choice(ids, 1000))
        q("Q2", "building by id", lambda: store.building(str(next(picks))), 50)
        q("Q3", f"openings of {lod4!r}", lambda: store.openings_of_building(lod4), 50)
        q(
            "Q4",
            f"surface polygons of buildings {height:.3f} m high",
            lambda: store.surface_polygons_of_buildings_with_height(height),
            50,
        )
        q(
            "Q5",
            f"buildings of {nrw_model} within 100 m",
            lambda: store.buildings_in_radius(nrw_model, outside[:2], 100.0),
            50,
        )
        s("P1", "outside among LOD2 buildings", outside, 100.0, 20)
        # The smallest radius (±2 %) that returns >= 45k polygons, like the thesis's P2.
        low, radius = 100.0, 100.0
        while store.select(outside, radius_m=radius).polygon_count < 45_000:
            low, radius = radius, radius * 1.5
        while radius - low > 0.02 * radius:
            mid_r = 0.5 * (low + radius)
            if store.select(outside, radius_m=mid_r).polygon_count >= 45_000:
                radius = mid_r
            else:
                low = mid_r
        big = s("P2", "outside, >= 45k polygons", outside, radius, 15)
        assert big.polygon_count >= 45_000 and big.triangle_count > 0
        s("P3", "inside a LOD2 building", inside[0], 100.0, 20)
        s("P4", "inside another LOD2 building", inside[1], 100.0, 20)
        s("P5", "inside the LOD4 room", room_point, 100.0, 20)
    conn.close()
    rss = psutil.Process().memory_info().rss / 2**20
    print(
        f"\n{'':4} {'what':58} {'wall ms':>8} {'best ms':>8} {'cpu ms':>8} {'peak MiB':>8}  result"
    )
    for name, what, ms, best, cpu, result, mib in rows:
        print(f"{name:4} {what:58} {ms:8.2f} {best:8.2f} {cpu:8.2f} {mib:8.1f}  {result}")
    print(f"process RSS {rss:.0f} MiB; medians; 2-core x86 Debian, no GPU, shared with other work")


def _lod2_interior_points(
    store: CityStore, conn: sqlite3.Connection, n: int, tile: int
) -> list[np.ndarray]:
    """Points 1.6 m above the ground surface centroid of LOD2 buildings of one tile."""
    import shapely

    rows = conn.execute(
        "SELECT b.id, AsBinary(g.geom) FROM buildings b JOIN geometries g ON g.building_id = b.id "
        "AND g.object_class = 'GroundSurface' WHERE b.gml_id LIKE ? AND b.lod = 2 "
        "GROUP BY b.id LIMIT ?",
        (f"%~t{tile}", n * 5),
    ).fetchall()
    out = []
    for _, wkb in rows:
        ground = shapely.from_wkb(wkb)
        p = shapely.point_on_surface(shapely.force_2d(ground))
        z = float(np.min(shapely.get_coordinates(ground, include_z=True)[:, 2])) + 1.6
        candidate = np.array([p.x, p.y, z])
        if store.decide(candidate).case == "in_building":
            out.append(candidate)
        if len(out) == n:
            return out
    raise AssertionError("no LOD2 interior points found")


def _room_point(conn: sqlite3.Connection, tile: int) -> np.ndarray:
    row = conn.execute(
        "SELECT min_x, min_y, min_z, max_x, max_y, max_z FROM rooms WHERE gml_id LIKE ? LIMIT 1",
        (f"%~t{tile}",),
    ).fetchone()
    b = np.asarray(row, float)
    return np.array([(b[0] + b[3]) / 2, (b[1] + b[4]) / 2, b[2] + 1.6])


def _outside_point(store: CityStore, conn: sqlite3.Connection, tile: int) -> np.ndarray:
    """A street point among the LOD2 buildings of a tile: the centre of its buildings, moved
    until no building box holds it."""
    row = conn.execute(
        "SELECT avg((min_x + max_x) / 2), avg((min_y + max_y) / 2), min(min_z) FROM buildings "
        "WHERE gml_id LIKE ? AND lod = 2",
        (f"%~t{tile}",),
    ).fetchone()
    rng = np.random.default_rng(3)
    for _ in range(200):
        p = np.array([row[0], row[1], row[2] + 1.6]) + np.r_[rng.normal(0, 30, 2), 0.0]
        if store.decide(p).case == "outside":
            return p
    raise AssertionError("no outside point found")
