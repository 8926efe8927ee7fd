"""Door candidates are read from the store by area: a door far from the camera is not read
until the camera comes near it, and what is read answers as reading every door does."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cityar_import.importer import import_files
from cityar_testing.shifted_citygml import shifted_copy
from cityar_tracker.absolute_pose.door_candidates import DoorCandidates

LOD4 = "lod4_building_v2.gml"
SHIFT_X_M = 1000.0
RADIUS_M = 30.0
EDGE_RADIUS_M = 6.0
MARGIN_M = 20.0


@pytest.fixture(scope="module")
def two_buildings_db(tmp_path_factory: pytest.TempPathFactory, sample_citygml: Path) -> str:
    folder = tmp_path_factory.mktemp("by_area")
    far = shifted_copy(sample_citygml / LOD4, folder / "far.gml", SHIFT_X_M)
    db = folder / "city.sqlite"
    import_files([sample_citygml / LOD4, far], db, progress=False)
    return str(db)


def _door_centres(candidates: DoorCandidates) -> dict[str, np.ndarray]:
    return {d.gml_id: d.corners.corners_map_m.mean(axis=0) for d in candidates.doors}


def _in_front(candidates: DoorCandidates, gml_id: str) -> np.ndarray:
    """3 m in front of a door (map, m)."""
    (door,) = (d for d in candidates.doors if d.gml_id == gml_id)
    return door.corners.corners_map_m.mean(axis=0) + 3.0 * door.corners.normal_map


def _faces(candidates: DoorCandidates, position_map_m: np.ndarray) -> list[tuple]:
    return [
        (f.door_id, f.corners_map_m.tolist(), f.camera_in_space, np.asarray(f.edges_map_m).tolist())
        for f in candidates.near(position_map_m, 0.5)
    ]


def test_a_far_door_is_read_once_the_camera_comes_near(two_buildings_db: str) -> None:
    every = DoorCandidates(two_buildings_db, RADIUS_M, EDGE_RADIUS_M)
    assert every.store.opening_count() == 4
    centres = _door_centres(every)  # a small database: every door, read before any position
    near_id, far_id = sorted(centres, key=lambda k: centres[k][0])
    assert centres[far_id][0] - centres[near_id][0] == pytest.approx(SHIFT_X_M)

    by_area = DoorCandidates(
        two_buildings_db, RADIUS_M, EDGE_RADIUS_M, refill_margin_m=MARGIN_M, max_doors_unplaced=0
    )
    assert by_area.near(None) == [] and by_area.doors == []  # no position: none read
    here = _in_front(every, near_id)
    faces = _faces(by_area, here)
    assert [f[0] for f in faces] == [near_id]
    assert far_id not in _door_centres(by_area)
    assert all(
        np.linalg.norm(o.corners.corners_map_m.mean(axis=0) - here) <= by_area.area_radius_m
        for o in by_area.openings
    )
    assert faces == _faces(every, here)
    # Within the margin nothing is read again; past it, the area moves with the camera.
    by_area.near(here + np.array([MARGIN_M - 1.0, 0.0, 0.0]))
    np.testing.assert_array_equal(by_area.area_centre_map_m, here)
    there = _in_front(every, far_id)
    faces = _faces(by_area, there)
    assert [f[0] for f in faces] == [far_id]
    assert set(_door_centres(by_area)) == {far_id}
    assert faces == _faces(every, there)
    assert by_area.room_at(there) == every.room_at(there) is not None
    assert by_area.room_at(here) == every.room_at(here)


def test_edges_reaching_past_the_area_are_asked_of_the_store(two_buildings_db: str) -> None:
    every = DoorCandidates(two_buildings_db, RADIUS_M, None)
    by_area = DoorCandidates(
        two_buildings_db, RADIUS_M, None, refill_margin_m=MARGIN_M, max_doors_unplaced=0
    )
    door = every.doors[0]
    here = door.corners.corners_map_m.mean(axis=0)
    (face,) = by_area.near(here + 2.0 * door.corners.normal_map)
    wide_m = by_area.area_radius_m + 5.0
    np.testing.assert_array_equal(
        by_area.edges_around(face, wide_m), every.edges_around(face, wide_m)
    )
