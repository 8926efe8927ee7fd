"""A damaged city database is a StoreError naming the file: from ``CityStore(...)``, from the
queries the nodes use (select, doors, footprints, terrain height) and from the nodes' start-up
functions (checked without ROS). Each damaged file is made from a real imported database."""

from __future__ import annotations

import math
import sqlite3
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cityar_msgs.srv import SelectScene, TerrainHeight
from cityar_store.city_store import CityStore
from cityar_store.errors import StoreError
from cityar_store.store_node import StoreService

# The tracker's modules at import time, before any test opens a CityStore: they import pyproj,
# and pyproj imported after mod_spatialite is loaded aborts the process at its exit (two PROJ
# libraries in one process).
from cityar_tracker.absolute_pose.door_candidates import DoorCandidates
from cityar_tracker.errors import TrackerError
from cityar_tracker.orientation.place import place_from_parameters
from cityar_tracker.position.position_estimator import PositionConfig
from cityar_tracker.position.store_estimator import PositionEstimatorByArea

IN_ROOM = (458880.0, 5438352.5, 113.6)
EAST_OF_BUILDING = (458890.0, 5438352.5, 113.6)
TERRAIN_AT_MAP = (2.0, 18.0)  # in the LOD4 file's TIN


def _truncated_to_half(data: bytes) -> bytes:
    return data[: len(data) // 2]


def _last_page_missing(data: bytes) -> bytes:
    page = int.from_bytes(data[16:18], "big")  # the header's page size
    return data[:-page]


def _tail_overwritten(fraction: float) -> Callable[[bytes], bytes]:
    def damage(data: bytes) -> bytes:
        keep = int(len(data) * fraction)
        return data[:keep] + np.random.default_rng(23).bytes(len(data) - keep)

    return damage


# Damage SQLite notices (the file's pages) or cannot read at all.
FILE_DAMAGE: dict[str, Callable[[bytes], bytes]] = {
    "truncated to half": _truncated_to_half,
    "last page missing": _last_page_missing,
    "tail from half overwritten with random bytes": _tail_overwritten(0.5),
    "last tenth overwritten with random bytes": _tail_overwritten(0.9),
    "last hundredth overwritten with random bytes": _tail_overwritten(0.99),
    "empty": lambda data: b"",
    "not SQLite": lambda data: b"this is no database, only text\n" * 200,
    "SQLite header only": lambda data: data[:100],
}

# Damage inside records SQLite does not notice: values of the wrong size, sign or encoding.
RECORD_DAMAGE: dict[str, str] = {
    "metadata text not UTF-8": "UPDATE metadata SET value = CAST(X'C3FFFE5B30' AS TEXT) "
    "WHERE key = 'origin'",
    "metadata origin not a point": "UPDATE metadata SET value = '[1.0, \"x\"]' WHERE key = 'origin'",
    "triangle blobs cut short": "UPDATE render_triangles SET vertices_map = "
    "substr(vertices_map, 1, 10)",
    "triangle counts negative": "UPDATE render_triangles SET n_triangles = -n_triangles - 1",
    "triangle counts too large": "UPDATE render_triangles SET n_triangles = n_triangles + 7",
}
KINDS = sorted([*FILE_DAMAGE, *RECORD_DAMAGE, "SQLite without the schema"])


def _damaged(kind: str, good: Path, folder: Path) -> Path:
    path = folder / f"{kind.replace(' ', '_')}.sqlite"
    if kind in FILE_DAMAGE:
        path.write_bytes(FILE_DAMAGE[kind](good.read_bytes()))
    elif kind in RECORD_DAMAGE:
        path.write_bytes(good.read_bytes())
        conn = sqlite3.connect(path)  # these tables have no SpatiaLite triggers
        conn.execute(RECORD_DAMAGE[kind])
        conn.commit()
        conn.close()
    else:
        conn = sqlite3.connect(path)
        conn.execute("CREATE TABLE notes (id INTEGER PRIMARY KEY, text TEXT)")
        conn.execute("INSERT INTO notes (text) VALUES ('a SQLite file, not a city database')")
        conn.commit()
        conn.close()
    return path


@pytest.fixture(params=KINDS)
def damaged(request: pytest.FixtureRequest, lod4_db: Path, tmp_path: Path) -> Path:
    return _damaged(request.param, lod4_db, tmp_path)


def _answer(call: Callable[[], object], path: Path) -> str:
    """What ``call`` gave: "ok", or "StoreError" (whose message must name the file); any
    other error fails the test."""
    try:
        call()
    except StoreError as err:
        assert str(path) in str(err), err
        return "StoreError"
    return "ok"


def _queries(store: CityStore) -> dict[str, Callable[[], object]]:
    """The queries the nodes make: the renderer's selection (through the store node), the
    absolute pose node's doors, the position node's footprints, walls, terrain and rooms."""
    return {
        "select in the room": lambda: store.select(IN_ROOM),
        "select outside": lambda: store.select(EAST_OF_BUILDING),
        "decide": lambda: store.decide(IN_ROOM),
        "doors": lambda: store.doors(("Door", "Window")),
        "footprints": lambda: store.footprints(),
        "wall segments": lambda: [store.wall_segments(b) for b, _ in store.all_buildings()],
        "terrain height": lambda: store.terrain_height(*TERRAIN_AT_MAP),
        "all triangles": lambda: store.all_triangles(),
    }


def test_the_store_and_its_queries_answer_store_error(damaged: Path) -> None:
    if _answer(lambda: CityStore(damaged).close(), damaged) == "StoreError":
        return
    # Damage the opening did not meet: each query answers, or fails with StoreError.
    with CityStore(damaged) as store:
        for query in _queries(store).values():
            _answer(query, damaged)


@pytest.mark.parametrize(
    "kind", ["empty", "not SQLite", "SQLite without the schema", "truncated to half"]
)
def test_what_the_message_says(kind: str, lod4_db: Path, tmp_path: Path) -> None:
    path = _damaged(kind, lod4_db, tmp_path)
    with pytest.raises(StoreError) as err:
        CityStore(path)
    expected = "damaged" if kind == "truncated to half" else "not a city database"
    assert expected in str(err.value) and str(path) in str(err.value)


@pytest.mark.parametrize(
    "kind", ["triangle blobs cut short", "triangle counts negative", "triangle counts too large"]
)
def test_record_damage_is_met_by_the_queries_that_read_it(
    kind: str, lod4_db: Path, tmp_path: Path
) -> None:
    path = _damaged(kind, lod4_db, tmp_path)
    with CityStore(path) as store:
        with pytest.raises(StoreError, match="looks damaged") as err:
            store.select(IN_ROOM)
        assert err.value.__cause__ is not None  # the decoding's error, for whoever debugs it
        with pytest.raises(StoreError, match="damaged"):
            store.all_triangles()
        # What does not read the triangles still answers.
        assert store.terrain_height(*TERRAIN_AT_MAP).method == "tin"
        assert store.decide(IN_ROOM).case == "in_room"


def test_damaged_metadata_is_met_by_the_opening(lod4_db: Path, tmp_path: Path) -> None:
    for kind in ("metadata text not UTF-8", "metadata origin not a point"):
        path = _damaged(kind, lod4_db, tmp_path)
        with pytest.raises(StoreError, match="damaged"):
            CityStore(path)


# ---- the nodes' start-up, without ROS ----------------------------------------------------------
class _Log:
    def __init__(self) -> None:
        self.errors: list[str] = []

    def error(self, text: str) -> None:
        self.errors.append(text)


def test_store_node_answers_a_damaged_database_with_failures(damaged: Path) -> None:
    log = _Log()
    service = StoreService(str(damaged), 1.6, 100.0, log)
    try:
        opened = _answer(service.store, damaged) == "ok"
        select = SimpleNamespace(
            position=SimpleNamespace(x=IN_ROOM[0], y=IN_ROOM[1], z=IN_ROOM[2]),
            radius_m=0.0,
            in_map_frame=False,
        )
        terrain = SimpleNamespace(
            x_map_m=TERRAIN_AT_MAP[0], y_map_m=TERRAIN_AT_MAP[1], body_height_m=-1.0
        )
        replies = [
            service.select_scene(select, SelectScene.Response()),
            service.terrain_height(terrain, TerrainHeight.Response()),
        ]
        # A failed call says why, naming the file, and is logged; the node keeps serving.
        for reply in replies:
            assert reply.success or str(damaged) in reply.message, reply.message
        assert len(log.errors) == sum(not r.success for r in replies)
        if not opened:
            assert not any(r.success for r in replies)
    finally:
        service.close()


def test_tracker_nodes_start_up_with_a_clean_error(damaged: Path) -> None:
    def position_start_up() -> None:  # what the position node does, StoreError → TrackerError
        with CityStore(damaged) as store:
            PositionEstimatorByArea(store, PositionConfig(), np.random.default_rng(0))

    for start_up in (
        lambda: place_from_parameters(str(damaged), math.nan, math.nan, ""),
        lambda: DoorCandidates(str(damaged), 30.0, 3.0),
    ):
        try:
            start_up()
        except TrackerError as err:
            assert str(damaged) in str(err)
    _answer(position_start_up, damaged)
