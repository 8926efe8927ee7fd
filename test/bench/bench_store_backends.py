"""The two backends side by side: the shared NRW LOD2 tile tiled ``BENCH_BACKEND_TILES`` times
(default 20; ids and coordinates offset, bench_import.make_tiled), imported with ``cityar import``
into a SpatiaLite file and into PostgreSQL + PostGIS (a cluster of its own: initdb in a temporary
folder, loopback, fsync off), then the same queries on both.

Prints: import MB/s (source file size / wall time of the command) and the importer's peak RSS;
append MB/s and peak RSS of one more tile (1.8 MB, fresh gml:ids, the next grid cell) appended
to a one-tile database and to the ``BENCH_BACKEND_TILES`` one (an append costs what it adds, in
time and memory, not the database's size); median and p95 latency (ms) of the selection (``select``, radius 100 m, at building centres
across the tiles), ``decide``, Q1–Q5 and ``doors`` near a position; and 32 concurrent store
clients (threads, each with its own store, ``select`` at random building centres) with their
p95. Run: ``make bench`` or ``.venv/bin/pytest test/bench/bench_store_backends.py -s -o
addopts=""``.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bench_import import TILE, _template, make_tiled

from cityar_store.city_store import CityStore, open_store
from cityar_testing.postgres_cluster import NO_SERVER_REASON, postgis_cluster, server_available

N_TILES = int(os.environ.get("BENCH_BACKEND_TILES", "20"))
RUNS = int(os.environ.get("BENCH_BACKEND_RUNS", "15"))
CLIENTS = 32
CALLS_PER_CLIENT = 5


def _import(source: Path, db: str, *, replace: bool = True) -> tuple[float, float]:
    """(wall s, peak RSS MB) of ``cityar import``: the importer's and its reader worker's
    ``VmHWM`` summed, sampled every 20 ms (not rusage: Linux carries the high-water mark over
    exec, from the forking pytest process)."""
    cityar = Path(sys.executable).parent / "cityar"
    argv = [str(cityar), "import", str(source), "--db", db, "--no-progress"]
    peaks: dict[int, int] = {}
    with tempfile.TemporaryFile("w+") as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen([*argv, *(["--replace"] if replace else [])], stderr=err)
        while proc.poll() is None:
            for pid in _with_children(proc.pid):
                peaks[pid] = max(peaks.get(pid, 0), _vm_hwm_kb(pid))
            time.sleep(0.02)
        seconds = time.perf_counter() - t0
        err.seek(0)
        assert proc.returncode == 0, err.read()[-3000:]
    return seconds, sum(peaks.values()) / 1024


def _with_children(pid: int) -> list[int]:
    out = [pid]
    with contextlib.suppress(OSError):
        for task in Path(f"/proc/{pid}/task").iterdir():
            out += [int(c) for c in (task / "children").read_text().split()]
    return out


def _vm_hwm_kb(pid: int) -> int:
    """The process's peak resident set (kB), 0 once it is gone."""
    with contextlib.suppress(OSError):
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    return 0


def _one_more_tile(src: Path, dst: Path, cell: int, n_tiles: int) -> None:
    """The tile's buildings in grid cell ``cell`` of make_tiled's grid for ``n_tiles`` (their
    gml:ids suffixed ``_<cell>``): a file to append to it."""
    header, body, footer = _template(src.read_text(encoding="utf-8"))
    cols = math.ceil(math.sqrt(n_tiles))
    dx, dy = cell % cols, cell // cols
    fields = {f"x{x}": str(x + dx) for x in (279, 280, 281)}
    fields.update({f"y{y}": str(y + dy) for y in (5656, 5657, 5658)})
    dst.write_text(header + body.format(s=f"_{cell}", **fields) + footer, encoding="utf-8")


def _latency_ms(fn: Callable[[Any], Any], args: list[Any]) -> tuple[float, float]:
    """(median, p95) ms of ``fn`` over ``args`` (cycled to RUNS calls, after one warm-up)."""
    fn(args[0])
    times = []
    for k in range(max(RUNS, len(args))):
        t0 = time.perf_counter()
        fn(args[k % len(args)])
        times.append(1000.0 * (time.perf_counter() - t0))
    return statistics.median(times), float(np.percentile(times, 95))


def _queries(store: CityStore, centres: list[np.ndarray]) -> dict[str, tuple[float, float]]:
    name = store._db.query("SELECT name FROM buildings WHERE name IS NOT NULL LIMIT 1")
    height = store._db.query(
        "SELECT measured_height_m FROM buildings WHERE measured_height_m IS NOT NULL LIMIT 1"
    )
    model = store._db.query("SELECT name FROM city_models LIMIT 1")[0][0]
    gml_ids = [g for g, _ in store.all_buildings()[:: max(1, len(centres))]][:RUNS]
    return {
        "select r=100 m": _latency_ms(lambda p: store.select(p, 100.0), centres),
        "decide": _latency_ms(lambda p: store.decide(p, 100.0), centres),
        "Q1 all buildings": _latency_ms(lambda _: store.all_buildings(), [0]),
        "Q2 building": _latency_ms(store.building, gml_ids),
        "Q3 openings of name": _latency_ms(
            lambda n: store.openings_of_building(n), [name[0][0] if name else ""]
        ),
        "Q4 polygons of height": _latency_ms(
            lambda h: store.surface_polygons_of_buildings_with_height(h),
            [height[0][0] if height else 0.0],
        ),
        "Q5 buildings in 200 m": _latency_ms(
            lambda p: store.buildings_in_radius(model, p, 200.0), centres
        ),
        "doors near (30 m)": _latency_ms(
            lambda p: store.doors(near_map_m=store.to_map(p), radius_m=30.0), centres
        ),
    }


def _concurrent_p95_ms(db: str, centres: list[np.ndarray]) -> tuple[float, float]:
    """(p95 ms, calls/s) of CLIENTS threads, each with its own store, selecting."""
    rng = np.random.default_rng(7)

    def client(seed: int) -> list[float]:
        own = np.random.default_rng(seed)
        with open_store(db) as store:
            store.select(centres[0], 100.0)
            times = []
            for _ in range(CALLS_PER_CLIENT):
                p = centres[int(own.integers(len(centres)))]
                t0 = time.perf_counter()
                store.select(p, 100.0)
                times.append(1000.0 * (time.perf_counter() - t0))
            return times

    t0 = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(CLIENTS) as pool:
        seeds = rng.integers(1 << 30, size=CLIENTS).tolist()
        times = [t for ts in pool.map(client, seeds) for t in ts]
    wall = time.perf_counter() - t0
    return float(np.percentile(times, 95)), len(times) / wall


def test_bench_store_backends(sample_citygml: Path, tmp_path: Path) -> None:
    if not server_available():
        pytest.skip(NO_SERVER_REASON)
    source = tmp_path / f"tiled_{N_TILES}.gml"
    make_tiled(sample_citygml / TILE, source, N_TILES)
    mb = source.stat().st_size / 1e6
    lite_db = str(tmp_path / "city.sqlite")
    extra = tmp_path / "one_more_tile.gml"
    _one_more_tile(sample_citygml / TILE, extra, N_TILES, N_TILES)
    extra_mb = extra.stat().st_size / 1e6
    with postgis_cluster() as cluster:
        url = cluster.new_database("bench")
        small = {"SpatiaLite": str(tmp_path / "small.sqlite"), "PostGIS": cluster.new_database()}
        figures: dict[str, dict[str, Any]] = {}
        for label, db in (("SpatiaLite", lite_db), ("PostGIS", url)):
            seconds, rss_mb = _import(source, db)
            _import(sample_citygml / TILE, small[label])
            appends = {}
            for size, target in (("1 tile", small[label]), (f"{N_TILES} tiles", db)):
                a_seconds, a_rss_mb = _import(extra, target, replace=False)
                appends[size] = (a_seconds, extra_mb / a_seconds, a_rss_mb)
            with open_store(db) as store:
                rows = store._db.query(
                    "SELECT min_x, min_y, min_z, max_x, max_y, max_z FROM buildings "
                    "WHERE min_x IS NOT NULL ORDER BY id"
                )
                step = max(1, len(rows) // RUNS)
                centres = [0.5 * (np.asarray(r[:3]) + np.asarray(r[3:])) for r in rows[::step]][
                    :RUNS
                ]
                n_polygons = store._db.query("SELECT count(*) FROM geometries")[0][0]
                figures[label] = {
                    "import": (seconds, mb / seconds, rss_mb),
                    "append": appends,
                    "queries": _queries(store, centres),
                }
            figures[label]["concurrent"] = _concurrent_p95_ms(db, centres)
    print(f"\n{N_TILES} tiles: {mb:.1f} MB of CityGML, {n_polygons} polygons")
    for label, f in figures.items():
        seconds, rate, rss = f["import"]
        print(f"{label:>10} import: {seconds:6.2f} s  {rate:5.2f} MB/s  peak RSS {rss:5.0f} MB")
        for size, (a_seconds, a_rate, a_rss) in f["append"].items():
            print(
                f"{label:>10} append {extra_mb:.1f} MB to {size:>9}: {a_seconds:6.2f} s  "
                f"{a_rate:5.2f} MB/s  peak RSS {a_rss:5.0f} MB"
            )
    print(f"{'query':<24} {'SpatiaLite median/p95 ms':>26} {'PostGIS median/p95 ms':>24}")
    for name in figures["SpatiaLite"]["queries"]:
        a = figures["SpatiaLite"]["queries"][name]
        b = figures["PostGIS"]["queries"][name]
        print(f"{name:<24} {a[0]:12.2f} / {a[1]:8.2f} {b[0]:12.2f} / {b[1]:8.2f}")
    for label, f in figures.items():
        p95, rate = f["concurrent"]
        print(f"{label:>10}: {CLIENTS} concurrent clients: select p95 {p95:.1f} ms, {rate:.0f}/s")
    assert figures["SpatiaLite"]["import"][0] > 0 and figures["PostGIS"]["import"][0] > 0
