"""CityStore on databases imported from the shared files, checked against the files themselves
(lxml) and against independent SQL counts."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import shapely
from lxml import etree

from cityar_store.city_store import CityStore
from cityar_store.errors import StoreError
from cityar_testing.citygml_reference import XmlBuilding, coordinates

GML = "{http://www.opengis.net/gml}"
BUILDING = "GML_7b1a5a6f-ddad-4c3d-a507-3eb9ee0a8e68"
CITY_MODEL = "GML_561a5a6f-ddad-4c3d-a507-3eb9ee0a8ecd"
EXTERIOR_DOOR = "GML_93096bbb-5155-47fb-ae2c-e2f9327f3007"
IN_ROOM = (458880.0, 5438352.5, 113.6)
EAST_OF_BUILDING = (458890.0, 5438352.5, 113.6)
NRW_MODEL = "LoD2_32_280_5657_1_NW"


def _sql(db: Path, query: str, params: tuple = ()) -> list[tuple]:
    conn = sqlite3.connect(db)
    try:
        return conn.execute(query, params).fetchall()
    finally:
        conn.close()


def _bbox_distance(bbox: np.ndarray, x: float, y: float) -> float:
    dx = max(bbox[0] - x, 0.0, x - bbox[3])
    dy = max(bbox[1] - y, 0.0, y - bbox[4])
    return float(np.hypot(dx, dy))


def _untriangulated(db: Path, building_gml_id: str) -> int:
    """Polygons the importer kept without render triangles (invalid beyond repair)."""
    return _sql(
        db,
        "SELECT count(*) FROM geometries g JOIN buildings b ON b.id = g.building_id "
        "WHERE b.gml_id = ? AND g.n_triangles = 0",
        (building_gml_id,),
    )[0][0]


# ---- selection (Fig 4.5) ---------------------------------------------------------------------
def test_select_in_the_lod4_room(lod4_db: Path, lod4_tree: etree._ElementTree) -> None:
    room = lod4_tree.find(".//{*}Room")
    # The room's own polygons, plus the polygons its openings reference by xlink (door, windows).
    referenced = [
        s.get("{http://www.w3.org/1999/xlink}href")
        for o in room.iter("{*}Door", "{*}Window")
        for s in o.iter(f"{GML}baseSurface")
    ]
    with CityStore(lod4_db) as store:
        scene = store.select(IN_ROOM)
    assert (scene.case, scene.building_id, scene.city_model_id) == ("in_room", BUILDING, CITY_MODEL)
    assert scene.room_id == _sql(lod4_db, "SELECT gml_id FROM rooms")[0][0]
    assert scene.polygon_count == len(room.findall(f".//{GML}Polygon")) + len(referenced)
    classes = Counter(scene.object_classes)
    assert classes["BuildingFurniture"] == 1 and classes["InteriorWallSurface"] == 4
    assert classes["Door"] == 1 and classes["Window"] == 2
    assert classes["FloorSurface"] == 1 and classes["CeilingSurface"] == 2
    assert "WallSurface" not in classes and "RoofSurface" not in classes
    assert EXTERIOR_DOOR not in scene.object_ids  # the room's own door object instead
    _check_render_ready(scene)
    _check_triangles_per_object(scene, lod4_db)


def test_select_outside_the_lod4_building(lod4_db: Path, lod4_tree: etree._ElementTree) -> None:
    building = lod4_tree.find(".//{*}Building")
    room = building.find(".//{*}Room")
    exterior = len(building.findall(f".//{GML}Polygon")) - len(room.findall(f".//{GML}Polygon"))
    with CityStore(lod4_db) as store:
        scene = store.select(EAST_OF_BUILDING)
    assert scene.case == "outside" and scene.building_id == "" and scene.room_id == ""
    assert scene.buildings_in_radius == [BUILDING]
    assert scene.polygon_count == exterior - _untriangulated(lod4_db, BUILDING)
    assert set(scene.object_classes) >= {"WallSurface", "RoofSurface", "Door", "Window"}
    assert not set(scene.object_classes) & {"InteriorWallSurface", "BuildingFurniture"}
    assert EXTERIOR_DOOR in scene.object_ids
    # The TIN relief around the building comes along, as its own batch.
    assert "TINRelief" in scene.object_classes
    _check_render_ready(scene)
    _check_triangles_per_object(scene, lod4_db)


def _lod2_interior_point(b: XmlBuilding) -> tuple[float, float, float]:
    ground = next(b.element.iter("{*}GroundSurface"))
    pts = coordinates(ground)
    point = shapely.Polygon(pts[:, :2]).representative_point()
    return point.x, point.y, float(pts[:, 2].min()) + 1.6


def test_select_in_an_lod2_building(nrw_db: Path, nrw_xml: list[XmlBuilding]) -> None:
    # A building without parts, tall enough to stand in (the box's z range > 3 m).
    simple = [
        b
        for b in nrw_xml
        if b.element.find(".//{*}BuildingPart") is None and b.bbox[5] - b.bbox[2] > 3.0
    ]
    target = max(simple, key=lambda b: len(b.polygons))
    with CityStore(nrw_db) as store:
        scene = store.select(_lod2_interior_point(target))
    assert (scene.case, scene.building_id, scene.room_id) == ("in_building", target.gml_id, "")
    assert scene.city_model_id != ""
    expected = len(target.polygons) - _untriangulated(nrw_db, target.gml_id)
    assert scene.polygon_count == expected
    assert scene.buildings_in_radius  # the neighbours were considered, not loaded
    _check_render_ready(scene)


def test_select_outside_among_lod2_buildings(nrw_db: Path, nrw_xml: list[XmlBuilding]) -> None:
    boxes = np.array([b.bbox for b in nrw_xml])
    centre = 0.5 * (boxes[:, :2].min(axis=0) + boxes[:, 3:5].max(axis=0))
    rng = np.random.default_rng(11)
    for _ in range(500):
        x, y = centre + rng.normal(0.0, 60.0, 2)
        if all(_bbox_distance(b, x, y) > 2.0 for b in boxes):
            break
    z = float(boxes[:, 2].min()) + 1.6
    radius = 100.0
    near = {b.gml_id for b in nrw_xml if _bbox_distance(b.bbox, x, y) <= radius}
    assert len(near) >= 3
    with CityStore(nrw_db) as store:
        scene = store.select((x, y, z), radius_m=radius)
    assert scene.case == "outside"
    assert set(scene.buildings_in_radius) == near
    expected = sum(len(b.polygons) for b in nrw_xml if b.gml_id in near)
    expected -= sum(_untriangulated(nrw_db, b) for b in near)
    assert scene.polygon_count == expected
    _check_render_ready(scene)
    _check_triangles_per_object(scene, nrw_db)


def test_select_far_away_is_outside_with_nothing(lod4_db: Path) -> None:
    with CityStore(lod4_db) as store:
        scene = store.select((400000.0, 5400000.0, 100.0))
    assert (scene.case, scene.city_model_id, scene.building_id, scene.room_id) == (
        "outside",
        "",
        "",
        "",
    )
    assert scene.object_ids == [] and scene.batches == [] and scene.polygon_count == 0
    assert scene.buildings_in_radius == [] and len(scene.terrain_points_map_m) == 0


def test_select_past_the_models_edge_shows_the_building(
    lod4_db: Path, lod4_tree: etree._ElementTree
) -> None:
    with CityStore(lod4_db) as store:
        east = store.bbox_model_m[3] + 10.0  # 10 m east of the model's box
        scene = store.select((east, IN_ROOM[1], IN_ROOM[2]), radius_m=30.0)
        near = store.select(EAST_OF_BUILDING, radius_m=30.0)
    assert (scene.case, scene.city_model_id) == ("outside", "")
    assert scene.buildings_in_radius == [BUILDING]
    # The same hull as seen from inside the model's box.
    assert scene.polygon_count == near.polygon_count > 0
    assert _city_objects(scene) == _city_objects(near)
    _check_render_ready(scene)


def test_select_at_a_position_that_is_not_a_finite_point_is_an_error(lod4_db: Path) -> None:
    with CityStore(lod4_db) as store:
        for bad in [(np.nan, IN_ROOM[1], IN_ROOM[2]), (IN_ROOM[0], np.inf, IN_ROOM[2])]:
            with pytest.raises(StoreError, match="not a finite point"):
                store.select(bad)
            with pytest.raises(StoreError, match="not a finite point"):
                store.decide(bad)
        # Not a point at all: said so, not taken for a damaged file.
        for bad in [IN_ROOM[:2], (*IN_ROOM, 1.0), "east"]:
            with pytest.raises(StoreError, match="not a point"):
                store.select(bad, in_map_frame=True)  # type: ignore[arg-type]


def test_select_in_map_frame_matches_model_crs(lod4_db: Path) -> None:
    with CityStore(lod4_db) as store:
        a = store.select(IN_ROOM)
        b = store.select(store.to_map(IN_ROOM), in_map_frame=True)
    assert (a.case, a.room_id, a.polygon_count) == (b.case, b.room_id, b.polygon_count)


def _check_triangles_per_object(scene, db: Path) -> None:
    """Each object's triangles in the batches are exactly its render triangles in the DB (the
    room's door: those of the polygon it references)."""
    got: dict[str, list[np.ndarray]] = {}
    for batch in scene.batches:
        tris = batch.vertices_map_m.reshape(-1, 3, 3)
        for i in np.unique(batch.triangle_object_index):
            got.setdefault(scene.object_ids[i], []).append(tris[batch.triangle_object_index == i])
    conn = sqlite3.connect(db)
    try:
        rows = conn.execute(
            "SELECT o.gml_id, t.vertices_map FROM render_triangles t "
            "JOIN objects o ON o.id = t.object_id"
        ).fetchall()
    finally:
        conn.close()
    expected: dict[str, list[bytes]] = {}
    for gml_id, blob in rows:
        expected.setdefault(gml_id, []).append(blob)
    for gml_id, chunks in got.items():
        if gml_id not in expected:
            continue  # terrain: its triangles live in terrain_triangles
        want = np.frombuffer(b"".join(expected[gml_id]), np.float32).reshape(-1, 3, 3)
        mine = np.concatenate(chunks)
        assert mine.shape == want.shape, gml_id
        key = lambda a: a.reshape(len(a), -1).tolist()  # noqa: E731
        assert sorted(key(mine)) == sorted(key(want)), gml_id


def _city_objects(scene) -> set[str]:
    """The scene's objects but the terrain's."""
    return {
        o for o, c in zip(scene.object_ids, scene.object_classes, strict=True) if c != "TINRelief"
    }


def _check_render_ready(scene) -> None:
    assert scene.batches
    for batch in scene.batches:
        assert batch.vertices_map_m.dtype == np.float32
        assert batch.vertices_map_m.shape == (3 * batch.triangle_count, 3)
        assert batch.triangle_object_index.max() < len(scene.object_ids)
    assert len(scene.object_ids) == len(set(scene.object_ids)) == len(scene.object_classes)
    # map-frame vertices stay near the origin (float32 is fine there).
    assert max(float(np.abs(b.vertices_map_m).max()) for b in scene.batches) < 5000.0


# ---- Q1–Q5 (thesis 5.2.1) ---------------------------------------------------------------------
def test_q1_all_buildings(nrw_db: Path, nrw_xml: list[XmlBuilding]) -> None:
    with CityStore(nrw_db) as store:
        got = store.all_buildings()
    assert sorted(g for g, _ in got) == sorted(b.gml_id for b in nrw_xml)


def test_q2_building_by_id(nrw_db: Path, nrw_xml: list[XmlBuilding]) -> None:
    target = nrw_xml[17]
    with CityStore(nrw_db) as store:
        row = store.building(target.gml_id)
        with pytest.raises(StoreError, match="no building"):
            store.building("DENW-nope")
    assert row["gml_id"] == target.gml_id
    assert row["measured_height_m"] == pytest.approx(target.measured_height)
    assert [row["min_x"], row["min_y"], row["max_x"], row["max_y"]] == pytest.approx(
        [target.bbox[0], target.bbox[1], target.bbox[3], target.bbox[4]], abs=1e-6
    )


def test_q3_openings_of_a_building_by_name(lod4_db: Path, lod4_tree: etree._ElementTree) -> None:
    building = lod4_tree.find(".//{*}Building")
    name = building.findtext(f"{GML}name")
    expected = Counter(e.tag.split("}")[1] for e in building.iter("{*}Door", "{*}Window"))
    with CityStore(lod4_db) as store:
        got = store.openings_of_building(name)
        assert store.openings_of_building("no such name") == []
    assert Counter(c for _, c, _ in got) == expected
    assert {b for _, _, b in got} == {BUILDING}
    assert EXTERIOR_DOOR in {g for g, _, _ in got}


def test_q4_surface_polygons_of_buildings_with_height(
    nrw_db: Path, nrw_xml: list[XmlBuilding]
) -> None:
    heights = Counter(b.measured_height for b in nrw_xml if b.measured_height is not None)
    height = next(h for h, n in heights.most_common() if n >= 2)
    expected = 0
    for b in nrw_xml:
        if b.measured_height == height:
            for surface in b.element.iter("{*}boundedBy"):
                expected += len(surface.findall(f".//{GML}Polygon"))
    with CityStore(nrw_db) as store:
        got = store.surface_polygons_of_buildings_with_height(height)
    assert len(got) == expected > 0
    independent = _sql(
        nrw_db,
        "SELECT count(*) FROM geometries WHERE object_id IN (SELECT s.id FROM boundary_surfaces s "
        "JOIN buildings b ON s.building_id = b.id WHERE abs(b.measured_height_m - ?) < 1e-6)",
        (height,),
    )[0][0]
    assert len(got) == independent


def test_q5_buildings_of_a_city_model_in_radius(nrw_db: Path, nrw_xml: list[XmlBuilding]) -> None:
    x, y = nrw_xml[40].bbox[[0, 1]] + 5.0
    radius = 150.0
    expected = {b.gml_id for b in nrw_xml if _bbox_distance(b.bbox, x, y) <= radius}
    with CityStore(nrw_db) as store:
        got = store.buildings_in_radius(NRW_MODEL, (x, y), radius)
        assert store.buildings_in_radius("another model", (x, y), radius) == []
    assert {g for g, _ in got} == expected
    assert [d for _, d in got] == sorted(d for _, d in got)


# ---- opening corners (thesis 4.3.2) -----------------------------------------------------------
def _door_polygon_points(tree: etree._ElementTree) -> np.ndarray:
    door = next(d for d in tree.iter("{*}Door") if d.get(f"{GML}id") == EXTERIOR_DOOR)
    return np.unique(coordinates(door), axis=0)


def test_lod4_door_corners_match_the_file(lod4_db: Path, lod4_tree: etree._ElementTree) -> None:
    pts = _door_polygon_points(lod4_tree)
    assert len(pts) == 4
    # The file's door lies in the plane x = 458884.9 of the east wall; seen from the east the
    # top-left corner is the southern top one.
    by_order = sorted(pts.tolist(), key=lambda p: (-p[2], p[1]))
    tl, tr = by_order[0], by_order[1]
    bl, br = sorted(by_order[2:], key=lambda p: p[1])
    expected = np.array([tl, tr, br, bl])
    with CityStore(lod4_db) as store:
        got = store.opening_corners(EXTERIOR_DOOR)
        doors = store.doors()
        near = store.doors(near_map_m=store.to_map((458886.0, 5438352.5, 113.0)), radius_m=3.0)
        far = store.doors(near_map_m=store.to_map((458800.0, 5438352.5, 113.0)), radius_m=3.0)
        windows = store.doors(("Window",))
        from_west = store.opening_corners(EXTERIOR_DOOR, store.to_map((458870.0, 5438352.5, 113.0)))
        with pytest.raises(StoreError, match="not a Door or Window"):
            store.opening_corners(BUILDING)
        with pytest.raises(StoreError, match="no object"):
            store.opening_corners("GML_missing")
        origin = store.origin_model_m
    np.testing.assert_allclose(got.corners_map_m + origin, expected, atol=1e-6)
    np.testing.assert_allclose(got.normal_map, [1.0, 0.0, 0.0], atol=1e-9)
    assert (got.width_m, got.height_m) == (pytest.approx(1.0), pytest.approx(2.0))
    np.testing.assert_allclose(from_west.corners_map_m + origin, expected[[1, 0, 3, 2]], atol=1e-6)

    assert len(doors) == len(list(lod4_tree.iter("{*}Door"))) == 2
    assert {d.gml_id for d in near} == {d.gml_id for d in doors} and far == []
    assert len(windows) == 4 and {w.object_class for w in windows} == {"Window"}
    assert {d.building_id for d in doors} == {BUILDING}
    outer = next(d for d in doors if d.gml_id == EXTERIOR_DOOR)
    inner = next(d for d in doors if d.gml_id != EXTERIOR_DOOR)
    assert outer.room_id is None and inner.room_id is not None
    np.testing.assert_allclose(outer.corners.corners_map_m, got.corners_map_m)
    # The room's door references the same polygon; it is seen from inside the room (west).
    np.testing.assert_allclose(inner.corners.normal_map, [-1.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(
        inner.corners.corners_map_m + origin, expected[[1, 0, 3, 2]], atol=1e-6
    )


def test_lod4_door_reveal_matches_the_walls_in_the_file(
    lod4_db: Path, lod4_tree: etree._ElementTree
) -> None:
    """The exterior door sits in the middle of its wall: the reveal on each side is the distance
    from the door's plane to the wall vertices that share a door corner's (y, z)."""
    door = _door_polygon_points(lod4_tree)
    door_x = float(door[0, 0])
    walls = np.vstack(
        [
            coordinates(w)
            for tag in ("WallSurface", "InteriorWallSurface")
            for w in lod4_tree.iter(f"{{*}}{tag}")
        ]
    )
    same_yz = np.any(np.all(np.abs(walls[:, None, 1:] - door[None, :, 1:]) < 1e-6, axis=2), axis=1)
    offsets = walls[same_yz, 0] - door_x
    east = float(offsets[offsets > 1e-6].min())
    west = float(-offsets[offsets < -1e-6].max())
    with CityStore(lod4_db) as store:
        got_east = store.opening_reveal_m(EXTERIOR_DOOR, [1.0, 0.0, 0.0])
        got_west = store.opening_reveal_m(EXTERIOR_DOOR, [-1.0, 0.0, 0.0])
        with pytest.raises(StoreError, match="not a Door or Window"):
            store.opening_reveal_m(BUILDING, [1.0, 0.0, 0.0])
    assert got_east == pytest.approx(east, abs=1e-3) and got_west == pytest.approx(west, abs=1e-3)
    assert 0.05 < got_east < 0.5


# ---- terrain height (thesis 4.3.1) ------------------------------------------------------------
def test_terrain_height_in_the_tin_and_beside_it(
    lod4_db: Path, lod4_tree: etree._ElementTree
) -> None:
    triangles = [coordinates(t)[:3] for t in lod4_tree.iter(f"{GML}Triangle")]
    tri = triangles[2]  # 458883 5438362 114, 458885 5438355 112, 458892 5438362 112
    inside = tri.mean(axis=0)
    # The plane through the triangle, solved independently of the store's barycentric code.
    a, b, c = np.linalg.solve(np.c_[tri[:, :2], np.ones(3)], tri[:, 2])
    expected_z = a * inside[0] + b * inside[1] + c
    with CityStore(lod4_db) as store:
        o = store.origin_model_m
        got = store.terrain_height(inside[0] - o[0], inside[1] - o[1])
        vertex = store.terrain_height(458883.0 - o[0], 5438362.0 - o[1])
        # Under the building the TIN has a hole: the nearest TIN points answer.
        under = store.terrain_height(458880.0 - o[0], 5438352.5 - o[1])
        device = store.device_height(458880.0 - o[0], 5438352.5 - o[1], body_height_m=1.7)
    assert got.method == "tin" and got.terrain_z_map_m + o[2] == pytest.approx(expected_z)
    assert vertex.terrain_z_map_m + o[2] == pytest.approx(114.0)
    assert under.method == "nearest_points" and under.n_points >= 3
    assert 112.0 <= under.terrain_z_map_m + o[2] <= 114.0
    assert device == pytest.approx(under.terrain_z_map_m + 1.7)


def test_no_terrain_is_an_error(nrw_db: Path) -> None:
    with CityStore(nrw_db) as store, pytest.raises(StoreError, match="no terrain"):
        store.terrain_height(0.0, 0.0)


# ---- object info, exports, errors -------------------------------------------------------------
def test_object_info_of_the_lod4_building(lod4_db: Path, lod4_tree: etree._ElementTree) -> None:
    building = lod4_tree.find(".//{*}Building")
    with CityStore(lod4_db) as store:
        info = store.object_info(BUILDING)
        door = store.object_info(EXTERIOR_DOOR)
        with pytest.raises(StoreError, match="no object"):
            store.object_info("nope")
    assert info.object_class == "Building" and info.parent_chain == [CITY_MODEL]
    assert info.info["name"] == building.findtext(f"{GML}name")
    assert info.info["year_of_construction"] == int(building.findtext("{*}yearOfConstruction"))
    street = building.find(".//{*}ThoroughfareName").text
    assert [a["thoroughfare"] for a in info.info["addresses"]] == [street]
    assert door.parent_chain[-2:] == [BUILDING, CITY_MODEL]
    assert door.info["class"] == "Door"


def test_all_triangles_footprints_and_walls(lod4_db: Path, nrw_db: Path) -> None:
    total = _sql(lod4_db, "SELECT sum(n_triangles) FROM render_triangles")[0][0]
    terrain = _sql(lod4_db, "SELECT count(*) FROM terrain_triangles")[0][0]
    with CityStore(lod4_db) as store:
        tris = store.all_triangles()
        walls = store.wall_segments(BUILDING)
        (footprint,) = store.footprints()
        o = store.origin_model_m
    assert tris.vertices_map_m.shape == (total + terrain, 3, 3)
    assert tris.vertices_map_m.dtype == np.float32
    assert len(tris.triangle_object_index) == len(tris.triangle_material_index) == total + terrain
    assert tris.triangle_object_index.max() < len(tris.object_ids)
    assert footprint.building_id == BUILDING
    assert footprint.polygon_map.area == pytest.approx(50.0, rel=1e-6)  # 10 m × 5 m ground slab
    # The west wall runs along x = 458875 from y 5438350 to 5438355.
    west = walls[np.all(np.isclose(walls[:, :, 0] + o[0], 458875.0), axis=1)]
    longest = west[np.argmax(np.linalg.norm(west[:, 1] - west[:, 0], axis=1))]
    np.testing.assert_allclose(np.sort(longest[:, 1] + o[1]), [5438350.0, 5438355.0], atol=1e-6)
    with CityStore(nrw_db) as store:
        n = len(store.footprints())
    assert n == _sql(nrw_db, "SELECT count(*) FROM buildings")[0][0]


def test_missing_and_foreign_databases(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="no city database"):
        CityStore(tmp_path / "absent.sqlite")
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"not a database at all" * 100)
    with pytest.raises(StoreError, match="not a city database"):
        CityStore(junk)


def test_highest_lod_per_building_part() -> None:
    from cityar_store.city_store import _highest_lod

    def row(object_id: int, lod: int | None, building: int, part: int | None) -> tuple:
        return (object_id, f"g{object_id}", "WallSurface", None, 1, b"", lod, building, part)

    rows = [row(1, 1, 10, None), row(2, 2, 10, None), row(3, 1, 10, 11), row(4, None, 12, None)]
    assert [r[0] for r in _highest_lod(rows)] == [2, 3, 4]
    assert all(len(r) == 7 for r in _highest_lod(rows))


# A minimal styled building written for this test: an X3DMaterial on the roof polygon only.
STYLED_GML = Path(__file__).parent / "data" / "styled_building.gml"


def test_material_batches(tmp_path: Path) -> None:
    db = tmp_path / "styled.sqlite"
    done = subprocess.run(
        [str(Path(sys.executable).parent / "cityar"), "import", str(STYLED_GML), "--db", str(db)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    with CityStore(db) as store:
        scene = store.select((500050.0, 5600050.0, 101.0))
    batches = {b.material_id: b for b in scene.batches}
    assert set(batches) == {"MAT_RED", "default:WallSurface"}
    red = batches["MAT_RED"]
    assert red.diffuse_rgba == pytest.approx((1.0, 0.0, 0.0, 0.75))
    assert {scene.object_ids[i] for i in red.triangle_object_index} == {"R1"}
    walls = batches["default:WallSurface"]
    assert {scene.object_ids[i] for i in walls.triangle_object_index} == {"W1"}
    assert walls.triangle_count == 4 and red.triangle_count == 2


def test_terrain_points_from_an_xyz_file(tmp_path: Path, sample_citygml: Path) -> None:
    # A 1 m DTM grid on the plane z = 110 + 0.01 (x - x0) + 0.02 (y - y0) around the building.
    x0, y0 = 458860.0, 5438340.0
    grid = np.array(
        [(x0 + i, y0 + j, 110 + 0.01 * i + 0.02 * j) for i in range(41) for j in range(41)]
    )
    xyz = tmp_path / "dtm.xyz"
    xyz.write_text("".join(f"{x:.3f} {y:.3f} {z:.3f}\n" for x, y, z in grid))
    db = tmp_path / "with_dtm.sqlite"
    done = subprocess.run(
        [
            str(Path(sys.executable).parent / "cityar"),
            "import",
            str(sample_citygml / "lod4_building_v2.gml"),
            "--terrain",
            str(xyz),
            "--db",
            str(db),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    at = np.array([458895.5, 5438345.5])  # a grid cell's centre outside the TIN
    with CityStore(db) as store:
        o = store.origin_model_m
        got = store.terrain_height(*(at - o[:2]))
        scene = store.select((458890.0, 5438352.0, 113.0), radius_m=15.0)
    # Inverse distance of the cell's 4 equidistant corners: their mean, the plane's value.
    assert got.method == "nearest_points" and got.n_points == 4
    assert got.terrain_z_map_m + o[2] == pytest.approx(110 + 0.01 * 35.5 + 0.02 * 5.5, abs=1e-6)
    inside = np.hypot(grid[:, 0] - 458890.0, grid[:, 1] - 5438352.0) <= 15.0
    assert len(scene.terrain_points_map_m) == int(inside.sum())
