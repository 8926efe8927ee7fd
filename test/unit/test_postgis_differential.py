"""The PostGIS backend answers as SpatiaLite does: every sample (data/citygml, data/citygml3,
data/cityjson, and the LOD4 building with a terrain point grid) imported into both, on a real
PostgreSQL + PostGIS server of the test session, and every store query compared.

Tolerance: ``TOLERANCE_M`` (1e-9 m) on float64 answers; the float32 triangles and everything
else (ids, classes, cases, counts, the order of rows the store sorts) must be identical. COPY
carries floats as their shortest round-trip text, so in practice everything is identical.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cityar_import.errors import CityImportError
from cityar_import.importer import import_files
from cityar_import.postgis_import import import_into_postgis
from cityar_store.city_store import CityStore, open_store
from cityar_store.errors import StoreError
from cityar_testing.postgres_cluster import PostgisCluster

REPO = Path(__file__).resolve().parents[2]
SAMPLES = sorted(
    p
    for folder in ("citygml", "citygml3", "cityjson")
    for p in (REPO / "data" / folder).glob("*")
    if p.suffix in (".gml", ".citygml", ".json", ".jsonl")
)
LOD4 = REPO / "data" / "citygml" / "lod4_building_v2.gml"
TOLERANCE_M = 1e-9


def _close(a: Any, b: Any, where: str) -> None:
    """Deep comparison: floats within TOLERANCE_M, arrays elementwise, the rest equal."""
    if isinstance(a, float) and isinstance(b, float):
        assert a == pytest.approx(b, abs=TOLERANCE_M, nan_ok=True), where
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape, where
        if a.dtype.kind == "f":
            np.testing.assert_allclose(a, b, rtol=0, atol=TOLERANCE_M, err_msg=where)
        else:
            assert np.array_equal(a, b), where
    elif isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _close(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple) and isinstance(b, list | tuple):
        assert len(a) == len(b), f"{where}: {len(a)} vs {len(b)}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{where}[{i}]")
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def _same_answer(lite: CityStore, pg: CityStore, method: str, *args: Any, part: str = "") -> None:
    """``method(*args)`` of both stores (its attribute ``part`` if given) agree, or both raise
    StoreError."""
    answers = []
    for store in (lite, pg):
        try:
            answer = getattr(store, method)(*args)
            answers.append(getattr(answer, part) if part else answer)
        except StoreError:
            answers.append("StoreError")
    _close(answers[0], answers[1], f"{method}{args}")


def _scene(store: CityStore, position_model_m: np.ndarray, radius_m: float) -> dict[str, Any]:
    """A selection in a form independent of the order the database returned rows in: per batch
    its triangles (object id, 9 vertex coordinates) sorted."""
    scene = store.select(position_model_m, radius_m)
    batches = {}
    for batch in scene.batches:
        tri = batch.vertices_map_m.reshape(-1, 9).astype(np.float64)
        obj = np.asarray(scene.object_ids, dtype=object)[batch.triangle_object_index]
        rows = sorted(zip(obj.tolist(), map(tuple, tri.tolist()), strict=True))
        batches[batch.material_id] = (batch.diffuse_rgba, rows)
    points = scene.terrain_points_map_m
    return {
        "case": scene.case,
        "ids": (scene.city_model_id, scene.building_id, scene.room_id),
        "objects": list(zip(scene.object_ids, scene.object_classes, strict=True)),
        "polygons": scene.polygon_count,
        "near": sorted(scene.buildings_in_radius),
        "batches": batches,
        "terrain_points": points[np.lexsort(points.T[::-1])] if len(points) else points,
    }


def _positions(store: CityStore) -> list[np.ndarray]:
    """Where to select: the model's centre at three heights, beside the model, the centre of
    the first buildings and of every room (model CRS, m)."""
    box = np.asarray(store.bbox_model_m, dtype=np.float64)
    centre = 0.5 * (box[:3] + box[3:])
    out = [centre + np.array([0.0, 0.0, dz]) for dz in (-1.0, 0.0, 1.0)]
    out.append(np.array([box[3] + 20.0, box[4] + 5.0, box[2] + 1.5]))
    rows = store._db.query(
        "SELECT min_x, min_y, min_z, max_x, max_y, max_z FROM buildings "
        "WHERE min_x IS NOT NULL ORDER BY id LIMIT 5"
    )
    rows += store._db.query(
        "SELECT min_x, min_y, min_z, max_x, max_y, max_z FROM rooms WHERE min_x IS NOT NULL"
    )
    out += [0.5 * (np.asarray(r[:3]) + np.asarray(r[3:])) + [0.0, 0.0, 0.3] for r in rows]
    return out


def _compare(lite: CityStore, pg: CityStore) -> None:
    _close(
        (lite.srid, lite.origin_model_m, lite.bbox_model_m),
        (pg.srid, pg.origin_model_m, pg.bbox_model_m),
        "metadata",
    )
    # Q1–Q5.
    buildings = lite.all_buildings()
    _close(buildings, pg.all_buildings(), "Q1")
    for gml_id, name in buildings[:20]:
        _close(lite.building(gml_id), pg.building(gml_id), f"Q2 {gml_id}")
        if name:
            _close(lite.openings_of_building(name), pg.openings_of_building(name), f"Q3 {name}")
    heights = lite._db.query("SELECT DISTINCT measured_height_m FROM buildings LIMIT 10")
    for (h,) in heights:
        if h is not None:
            q4 = lite.surface_polygons_of_buildings_with_height(h)
            _close(q4, pg.surface_polygons_of_buildings_with_height(h), f"Q4 {h}")
    box = np.asarray(lite.bbox_model_m)
    centre = 0.5 * (box[:3] + box[3:])
    for (model,) in lite._db.query("SELECT DISTINCT name FROM city_models"):
        for radius_m in (5.0, 50.0, 500.0):
            q5 = lite.buildings_in_radius(model, centre, radius_m)
            _close(q5, pg.buildings_in_radius(model, centre, radius_m), f"Q5 {model} {radius_m}")
    # Selection.
    for p in _positions(lite):
        for radius_m in (10.0, 100.0):
            d_lite, d_pg = lite.decide(p, radius_m), pg.decide(p, radius_m)
            _close(
                (d_lite.case, d_lite.city_model_id, d_lite.building_id, d_lite.room_id),
                (d_pg.case, d_pg.city_model_id, d_pg.building_id, d_pg.room_id),
                f"decide {p}",
            )
            _close(sorted(d_lite.buildings_in_radius), sorted(d_pg.buildings_in_radius), "near")
            _close(_scene(lite, p, radius_m), _scene(pg, p, radius_m), f"select {p} {radius_m}")
    # Object info of every object (the first 300), openings, rooms, buildings in plan.
    for (gml_id,) in lite._db.query("SELECT gml_id FROM objects ORDER BY id LIMIT 300"):
        _close(lite.object_info(gml_id), pg.object_info(gml_id), f"object_info {gml_id}")
    doors = lite.doors(("Door", "Window"))
    _close(
        [(d.gml_id, d.building_id, d.room_id, d.corners.corners_map_m) for d in doors],
        [(d.gml_id, d.building_id, d.room_id, d.corners.corners_map_m) for d in pg.doors(("Door", "Window"))],
        "doors",
    )  # fmt: skip
    for d in doors:
        camera = d.corners.corners_map_m.mean(axis=0) + 3.0 * d.corners.normal_map
        _same_answer(lite, pg, "opening_corners", d.gml_id, camera, part="corners_map_m")
        _same_answer(lite, pg, "opening_reveal_m", d.gml_id, d.corners.normal_map)
    for (room,) in lite._db.query("SELECT gml_id FROM rooms"):
        _close(lite.room_edges(room), pg.room_edges(room), f"room_edges {room}")
    _close(
        [(f.building_id, f.polygon_map.wkb) for f in lite.footprints()],
        [(f.building_id, f.polygon_map.wkb) for f in pg.footprints()],
        "footprints",
    )
    for gml_id, _ in buildings[:5]:
        _close(lite.wall_segments(gml_id), pg.wall_segments(gml_id), f"walls {gml_id}")
    centre = (box[:2] + box[3:5]) / 2 - lite.origin_model_m[:2]
    f_lite, f_pg = lite.facade_edges(*centre, 100.0), pg.facade_edges(*centre, 100.0)
    _close(
        (f_lite.segments_map_m, f_lite.normals_map, f_lite.points_map_m),
        (f_pg.segments_map_m, f_pg.normals_map, f_pg.points_map_m),
        "facade_edges",
    )
    # Terrain heights on a grid over the model, and every triangle.
    for x in np.linspace(box[0], box[3], 5) - lite.origin_model_m[0]:
        for y in np.linspace(box[1], box[4], 5) - lite.origin_model_m[1]:
            _same_answer(lite, pg, "terrain_height", x, y)
    t_lite, t_pg = lite.all_triangles(), pg.all_triangles()
    _close(
        (t_lite.vertices_map_m, t_lite.triangle_object_index, t_lite.object_ids),
        (t_pg.vertices_map_m, t_pg.triangle_object_index, t_pg.object_ids),
        "all_triangles",
    )
    _close(
        (t_lite.object_classes, t_lite.triangle_material_index, t_lite.materials),
        (t_pg.object_classes, t_pg.triangle_material_index, t_pg.materials),
        "all_triangles materials",
    )


@pytest.fixture(scope="module")
def terrain_grid(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """E N H points (model CRS, m) every 4 m around the LOD4 building."""
    path = tmp_path_factory.mktemp("terrain") / "grid.xyz"
    with open_store_of(LOD4, tmp_path_factory) as store:
        box = store.bbox_model_m
    xs = np.arange(box[0] - 20.0, box[3] + 20.0, 4.0)
    ys = np.arange(box[1] - 20.0, box[4] + 20.0, 4.0)
    rows = [
        f"{x:.3f} {y:.3f} {box[2] + 0.01 * (x - xs[0]) - 0.02 * (y - ys[0]):.3f}"
        for x in xs
        for y in ys
    ]
    path.write_text("\n".join(rows) + "\n")
    return path


def open_store_of(source: Path, tmp_path_factory: pytest.TempPathFactory) -> CityStore:
    db = tmp_path_factory.mktemp("lite") / "city.sqlite"
    import_files([source], db, progress=False)
    return CityStore(db)


@pytest.fixture(scope="module")
def postgis_url(postgis: PostgisCluster) -> str:
    """One database of the session's cluster for this module: each test replaces its content."""
    return postgis.new_database("differential")


def _both(
    sources: list[Path], terrain: list[Path], url: str, tmp: Path
) -> tuple[CityStore, CityStore]:
    """``sources`` imported into a SpatiaLite file and (replacing what was there) the PostGIS
    database at ``url``: both stores. A sample SpatiaLite refuses must be refused by PostGIS
    too (then the test is skipped)."""
    db = tmp / "city.sqlite"
    try:
        import_files(sources, db, terrain=terrain, progress=False)
    except CityImportError as err:
        with pytest.raises(CityImportError):
            import_into_postgis(sources, url, terrain=terrain, replace=True, progress=False)
        pytest.skip(f"{sources[0].name} is not importable ({err}); PostGIS refused it too")
    import_into_postgis(sources, url, terrain=terrain, replace=True, progress=False)
    return open_store(db), open_store(url)


@pytest.mark.parametrize("sample", SAMPLES, ids=lambda p: p.name)
def test_postgis_answers_as_spatialite(postgis_url: str, tmp_path: Path, sample: Path) -> None:
    lite, pg = _both([sample], [], postgis_url, tmp_path)
    with lite, pg:
        _compare(lite, pg)


def test_postgis_answers_as_spatialite_with_terrain_points(
    postgis_url: str, tmp_path: Path, terrain_grid: Path
) -> None:
    lite, pg = _both([LOD4], [terrain_grid], postgis_url, tmp_path)
    with lite, pg:
        assert lite.terrain_height(0.0, 0.0).method in ("tin", "nearest_points")
        assert len(lite.select(lite.to_model([0.0, 0.0, 1.0]), 30.0).terrain_points_map_m) > 0
        _compare(lite, pg)


# Two files of one CRS (EPSG:25832) and no ties between them: the NRW tile, then the LOD4
# building (rooms, doors), appended.
APPEND_FIRST = REPO / "data" / "citygml" / "LoD2_32_280_5657_1_NW.gml"


def _pg_counts(url: str) -> dict[str, int]:
    import psycopg

    with psycopg.connect(url) as conn:
        return {
            t: conn.execute(f"SELECT count(*) FROM cityar.{t}").fetchone()[0]
            for t in ("objects", "geometries", "render_triangles", "object_bbox_rtree")
        }


def test_postgis_append_answers_as_importing_all_at_once(
    postgis_url: str, tmp_path: Path, terrain_grid: Path
) -> None:
    """PostGIS: the tile, then the LOD4 building and a terrain grid appended; SpatiaLite: all at
    once. Every answer (ids included) the same; appending the tile again is refused (its gml:ids
    are there already) and changes nothing."""
    db = tmp_path / "city.sqlite"
    import_files([APPEND_FIRST, LOD4], db, terrain=[terrain_grid], progress=False)
    import_into_postgis([APPEND_FIRST], postgis_url, replace=True, progress=False)
    import_into_postgis([LOD4], postgis_url, terrain=[terrain_grid], progress=False)
    with open_store(db) as lite, open_store(postgis_url) as pg:
        door_map_m = lite.doors()[0].corners.corners_map_m.mean(axis=0)
        assert lite.terrain_height(*door_map_m[:2]).method in ("tin", "nearest_points")
        _compare(lite, pg)
    before = _pg_counts(postgis_url)
    with pytest.raises(CityImportError, match="is in the database already"):
        import_into_postgis([APPEND_FIRST], postgis_url, progress=False)
    assert _pg_counts(postgis_url) == before
