"""The candidate doors of the shipped LOD4 building (one room, its door also modelled as the
building's exterior door, two windows in a perpendicular wall): which doors, which face a
camera sees from where, and the model edges around each."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cityar_tracker.absolute_pose.door_association import CandidateDoor
from cityar_tracker.absolute_pose.door_candidates import DoorCandidates
from cityar_tracker.errors import TrackerError

DOOR_ID = "cityar-f1-12"
ROOM_ID = "cityar-f1-8"
WINDOW_IDS = ("cityar-f1-14", "cityar-f1-15")  # 4.5 m apart in the room's south wall
RADIUS_M = 30.0
EDGE_RADIUS_M = 6.0


@pytest.fixture(scope="module")
def candidates(lod4_db: Path) -> DoorCandidates:
    return DoorCandidates(str(lod4_db), RADIUS_M, EDGE_RADIUS_M)


def _door(candidates: DoorCandidates) -> tuple[np.ndarray, np.ndarray]:
    """The door's centre (map, m) and the normal the store gives it (unit, map)."""
    (door,) = candidates.doors
    return door.corners.corners_map_m.mean(axis=0), door.corners.normal_map


def _room_side(candidates: DoorCandidates, distance_m: float) -> np.ndarray:
    """A position ``distance_m`` in front of the door on the room's side (map, m)."""
    centre, normal = _door(candidates)
    box = candidates.store.object_info(ROOM_ID).info
    room_centre = np.array([(box[f"min_{a}"] + box[f"max_{a}"]) / 2 for a in "xyz"])
    into_room = (
        1.0
        if float((room_centre - candidates.store.origin_model_m - centre) @ normal) > 0
        else -1.0
    )
    return centre + into_room * distance_m * normal


def _outline(corners: np.ndarray) -> np.ndarray:
    return np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)


def test_a_door_modelled_twice_is_one_candidate_the_rooms(candidates: DoorCandidates) -> None:
    assert len(candidates.store.doors()) == 2
    assert [d.gml_id for d in candidates.doors] == [DOOR_ID]
    assert candidates.doors[0].room_id == ROOM_ID


def test_from_inside_the_room_the_door_faces_the_camera_with_the_rooms_edges(
    candidates: DoorCandidates,
) -> None:
    camera = _room_side(candidates, 3.0)
    (face,) = candidates.near(camera)
    centre, _ = _door(candidates)
    assert face.door_id == DOOR_ID
    assert float((camera - centre) @ face.normal_map) > 0
    assert face.camera_in_space
    assert face.space_map_xy is not None and face.in_space(camera)
    room_edges = candidates.store.room_edges(ROOM_ID)
    assert face.edges_map_m is not None
    np.testing.assert_allclose(face.edges_map_m[:4], _outline(face.corners_map_m))
    np.testing.assert_allclose(face.edges_map_m[4:], room_edges)


def test_from_outside_the_door_is_seen_mirrored_without_the_rooms_edges(
    candidates: DoorCandidates,
) -> None:
    inside = _room_side(candidates, 3.0)
    outside = _room_side(candidates, -3.0)
    (inner,) = candidates.near(inside)
    (outer,) = candidates.near(outside)
    centre, _ = _door(candidates)
    assert float((outside - centre) @ outer.normal_map) > 0
    np.testing.assert_allclose(outer.normal_map, -inner.normal_map, atol=1e-9)
    # The same four corners, in the order (TL, TR, BR, BL) a camera on this side sees them.
    assert not np.allclose(outer.corners_map_m, inner.corners_map_m)
    np.testing.assert_allclose(
        np.sort(outer.corners_map_m, axis=0), np.sort(inner.corners_map_m, axis=0), atol=1e-9
    )
    assert not outer.camera_in_space
    # The windows sit in a perpendicular wall: only the door's own outline is around it.
    assert outer.edges_map_m is not None
    np.testing.assert_allclose(outer.edges_map_m, _outline(outer.corners_map_m))


def test_a_door_beyond_the_radius_is_no_candidate(candidates: DoorCandidates) -> None:
    assert [d.door_id for d in candidates.near(_room_side(candidates, RADIUS_M - 1.0))] == [DOOR_ID]
    assert candidates.near(_room_side(candidates, RADIUS_M + 1.0)) == []


def test_without_a_position_both_faces_of_every_door_are_candidates(
    candidates: DoorCandidates,
) -> None:
    faces = candidates.near(None)
    assert [f.door_id for f in faces] == [DOOR_ID, DOOR_ID]
    np.testing.assert_allclose(faces[0].normal_map, -faces[1].normal_map, atol=1e-9)
    assert sorted(f.camera_in_space for f in faces) == [False, True]


def test_a_face_is_built_once_and_shared_by_the_positions_on_its_side(
    candidates: DoorCandidates,
) -> None:
    (near,) = candidates.near(_room_side(candidates, 1.0))
    (far,) = candidates.near(_room_side(candidates, 5.0))
    assert near is far


def test_without_an_edge_radius_the_candidates_carry_no_edges(lod4_db: Path) -> None:
    plain = DoorCandidates(str(lod4_db), RADIUS_M)
    assert all(face.edges_map_m is None for face in plain.near(None))


def test_the_openings_within_the_edge_radius_in_a_parallel_wall_join_a_faces_edges(
    candidates: DoorCandidates,
) -> None:
    store = candidates.store
    window = store.opening_corners(WINDOW_IDS[0])
    face = CandidateDoor(WINDOW_IDS[0], window.corners_map_m, window.normal_map)
    other = next(o for o in candidates.openings if o.gml_id == WINDOW_IDS[1])
    apart_m = float(
        np.linalg.norm(other.corners.corners_map_m.mean(axis=0) - window.corners_map_m.mean(axis=0))
    )
    near = candidates.edges_around(face, apart_m + 0.5)
    assert near.shape == (8, 2, 3)
    np.testing.assert_allclose(near[:4], _outline(window.corners_map_m))
    np.testing.assert_allclose(near[4:], _outline(other.corners.corners_map_m))
    assert candidates.edges_around(face, apart_m - 0.5).shape == (4, 2, 3)


def test_the_tracking_edges_are_the_rooms_inside_it_and_the_facades_outside(
    candidates: DoorCandidates,
) -> None:
    inside = _room_side(candidates, 3.0)
    assert candidates.room_at(inside) == ROOM_ID
    edges = candidates.tracking_edges(inside)
    assert edges is not None and edges.shape[1:] == (2, 3) and len(edges) > 12
    np.testing.assert_allclose(edges, candidates.store.room_edges(ROOM_ID))
    outside = _room_side(candidates, -3.0)
    assert candidates.room_at(outside) is None
    facade = candidates.tracking_edges(outside)
    assert facade is not None and facade.shape[1:] == (2, 3) and len(facade) >= 4
    # From in front of the door the camera sees the door's wall and the roof's near slope, no
    # line of the wall behind the building.
    centre, _ = _door(candidates)
    away = (centre - outside)[:2] / np.linalg.norm((centre - outside)[:2])
    (footprint,) = candidates.store.footprints()
    corners_xy = np.asarray(footprint.polygon_map.exterior.coords)[:, :2]
    depth_m = float(np.max((corners_xy - centre[:2]) @ away))
    assert depth_m > 4.0
    assert np.all((facade.reshape(-1, 3)[:, :2] - centre[:2]) @ away < depth_m - 0.5)
    assert candidates.tracking_edges(outside) is facade


def test_an_unreadable_database_is_a_tracker_error_naming_it(tmp_path: Path) -> None:
    missing = tmp_path / "missing.sqlite"
    with pytest.raises(TrackerError, match=r"missing\.sqlite"):
        DoorCandidates(str(missing), RADIUS_M)


def test_a_coarse_position_near_the_doors_plane_leaves_both_faces(
    candidates: DoorCandidates,
) -> None:
    """1 m in front of the door with a σ of 3 m the position may be on either side: both
    faces are candidates; with σ 0.3 m, or 8 m away with σ 3 m, only the side it is on."""
    near = _room_side(candidates, 1.0)
    assert len(candidates.near(near, position_sigma_m=3.0)) == 2
    assert len(candidates.near(near, position_sigma_m=0.3)) == 1
    assert len(candidates.near(_room_side(candidates, 8.0), position_sigma_m=3.0)) == 1
