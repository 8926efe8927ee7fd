"""The model doors an absolute pose run may see: read from the city store by area, around the
position the camera is at, deduplicated, each face (the side a camera stands on) built on first
use with its corners, reveal, free space (room box or building footprint) and the model edges
around it. ROS-free: the node shell builds one at start-up.

By area: the doors and openings within ``radius_m + edge_radius_m + refill_margin_m`` of a
position are read when the camera first has one, and read again around the new position once it
has moved more than ``refill_margin_m`` from there. Whatever a query at a position within the
margin asks for (doors within ``radius_m``, openings within ``edge_radius_m`` of them) lies in
the area read, so the answers are those of reading every door of the database, at the cost of
the doors nearby (a city's doors never all in memory, nor read at start).

Everything is in ``map`` (m): the store's model CRS minus the database's origin.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from cityar_store.city_store import Door, open_store
from cityar_store.errors import StoreError
from cityar_store.facade_edges import FacadeEdges
from cityar_tracker.absolute_pose.door_association import SPACE_MARGIN_M, CandidateDoor
from cityar_tracker.absolute_pose.facade_visibility import visible_facade_edges
from cityar_tracker.errors import TrackerError

# A coarse position nearer a door's plane than this many of its σ does not tell its faces apart.
FACE_SIDE_SIGMAS = 2.0
# How far in front of a door's face (past the doorway's slack, m) the side it faces is probed.
FACE_PROBE_M = 0.5
# Facade edges are read from the store for the buildings within FACADE_RADIUS_M (m) of where
# the camera was, again once it has moved FACADE_REREAD_M (m) from there; which of them it sees
# is worked out again when it has moved FACADE_VIEW_STEP_M (m).
FACADE_RADIUS_M = 80.0
FACADE_REREAD_M = 20.0
FACADE_VIEW_STEP_M = 0.25
# How far (m) the camera moves from where the doors were read before they are read again.
REFILL_MARGIN_M = 50.0
# Asked for doors before any position is known, a database with at most this many doors gives
# them all (each side a candidate); a larger one gives none until a position comes.
MAX_DOORS_UNPLACED = 500


class DoorCandidates:
    """Model doors from the city store near a position, with the corners facing the camera and,
    with ``edge_radius_m``, the model edges around each face (None: no edges).

    ``radius_m`` (m): a door whose centre is farther from the coarse position is no candidate.
    ``edge_radius_m`` (m): the other openings within it, in walls parallel to the door, join the
    door's outline as its edges. ``refill_margin_m`` (m): see the module docstring. A room is
    known by its doors: one whose doors are all over ``radius_m + edge_radius_m`` from a
    position inside it is not found there. ``n_doors``: the database's doors (counted at start;
    an unreadable database raises TrackerError here)."""

    def __init__(
        self,
        db: str,
        radius_m: float,
        edge_radius_m: float | None = None,
        *,
        refill_margin_m: float = REFILL_MARGIN_M,
        max_doors_unplaced: int = MAX_DOORS_UNPLACED,
    ) -> None:
        if not (radius_m > 0 and refill_margin_m > 0):
            raise TrackerError(
                f"door radius ({radius_m} m) and refill margin ({refill_margin_m} m) must be > 0"
            )
        self._db = db
        try:
            self.store = open_store(db)
            # Read at start, so an unreadable openings table stops the node there.
            self.n_doors = self.store.opening_count()
        except StoreError as err:
            raise TrackerError(f"city database {db}: {err}") from None
        self.radius_m = radius_m
        self.edge_radius_m = edge_radius_m
        self.refill_margin_m = refill_margin_m
        self.max_doors_unplaced = max_doors_unplaced
        # The area read: its centre (map, m; None: every door of the database) and radius.
        self.area_centre_map_m: np.ndarray | None = None
        self.area_radius_m = radius_m + (edge_radius_m or 0.0) + refill_margin_m
        self._loaded = False
        self._doors: list[Door] = []
        self._openings: list[Door] = []
        self._cache: dict[tuple[str, int], CandidateDoor] = {}
        self._rooms: dict[str, str] = {}
        self._room_boxes: dict[str, np.ndarray] = {}
        self._spaces: dict[str, BaseGeometry | None] = {}
        self._room_edge_cache: dict[str, np.ndarray] = {}
        self._facades: tuple[np.ndarray, FacadeEdges] | None = None
        self._facade_view: tuple[tuple[int, ...], np.ndarray | None] | None = None

    @property
    def doors(self) -> list[Door]:
        """The doors read (deduplicated): those of the area around the last position, or,
        before any, every door of a database with at most ``max_doors_unplaced``."""
        if not self._loaded:
            self._read_unplaced()
        return self._doors

    @property
    def openings(self) -> list[Door]:
        """The doors and windows read with :attr:`doors` (not deduplicated)."""
        if not self._loaded:
            self._read_unplaced()
        return self._openings

    def _read_unplaced(self) -> None:
        if self.n_doors <= self.max_doors_unplaced:
            self._read(None)

    def _ensure_area(self, position_map_m: np.ndarray) -> None:
        """Read the doors around the position unless those read cover it (module docstring)."""
        if self._loaded and self.area_centre_map_m is None:
            return  # every door of the database is read
        if (
            self.area_centre_map_m is None
            or float(np.linalg.norm(position_map_m - self.area_centre_map_m)) > self.refill_margin_m
        ):
            self._read(np.asarray(position_map_m, np.float64).copy())

    def _read(self, centre_map_m: np.ndarray | None) -> None:
        """Read the doors and openings within ``area_radius_m`` of the centre (None: all);
        what was built for doors still in the area is kept, the rest dropped."""
        near = None if centre_map_m is None else centre_map_m.tolist()
        try:
            # One physical door may be two model doors (a room's door referencing the
            # building's exterior door): keep one per place, the room's.
            doors: list[Door] = []
            found = self.store.doors(("Door",), near, self.area_radius_m)
            for door in sorted(found, key=lambda d: d.room_id is None):
                centre = door.corners.corners_map_m.mean(axis=0)
                if all(
                    np.linalg.norm(centre - kept.corners.corners_map_m.mean(axis=0)) > 0.05
                    for kept in doors
                ):
                    doors.append(door)
            openings = self.store.doors(("Door", "Window"), near, self.area_radius_m)
            ids = {d.gml_id for d in doors}
            rooms = {d.gml_id: d.room_id for d in doors if d.room_id}
            room_boxes = {
                door_id: box
                for door_id, room in rooms.items()
                if (
                    box := (
                        self._room_boxes[door_id]
                        if door_id in self._room_boxes
                        else self._box_of(room)
                    )
                )
                is not None
            }
            self._rooms, self._room_boxes = rooms, room_boxes
            self._spaces = {
                d.gml_id: self._spaces[d.gml_id] if d.gml_id in self._spaces else self._space(d)
                for d in doors
            }
        except StoreError as err:
            raise TrackerError(f"city database {self._db}: {err}") from None
        self._doors, self._openings = doors, openings
        self._cache = {k: v for k, v in self._cache.items() if k[0] in ids}
        self._room_edge_cache = {
            k: v for k, v in self._room_edge_cache.items() if k in set(rooms.values())
        }
        self.area_centre_map_m = centre_map_m
        self._loaded = True

    def _box_of(self, gml_id: str) -> np.ndarray | None:
        """The bounding box (2×3: min, max corner, map, m) of a store object, None if unknown."""
        try:
            info = self.store.object_info(gml_id).info
            box = np.array(
                [[info[f"min_{a}"] for a in "xyz"], [info[f"max_{a}"] for a in "xyz"]],
                dtype=np.float64,
            )
        except (StoreError, KeyError, TypeError):
            return None
        return box - self.store.origin_model_m

    def _space(self, door: Door) -> BaseGeometry | None:
        """The plan (map xy) of the space a door belongs to: its room's box, else its
        building's footprint; None when neither is known."""
        box = self._room_boxes.get(door.gml_id)
        if box is not None:
            return shapely.box(*box[0, :2], *box[1, :2])
        if not door.building_id:
            return None
        try:
            footprints = self.store.footprints([door.building_id])
        except StoreError:
            return None
        return shapely.union_all([f.polygon_map for f in footprints]) if footprints else None

    def near(
        self, position_map_m: np.ndarray | None, position_sigma_m: float = 0.0
    ) -> list[CandidateDoor]:
        """Candidate doors with their corners as seen from the camera's side. The side is
        unknown without a coarse position, and also where the position is within
        ``FACE_SIDE_SIGMAS`` of its σ (``position_sigma_m``, m) of the door's plane (a camera at
        a grazing angle, a GNSS fix off by metres): then both faces of the door are candidates
        (a door is seen from either side, mirrored) and the association decides. Without a
        position: the doors read last (see :attr:`doors`)."""
        if position_map_m is not None:
            position_map_m = np.asarray(position_map_m, np.float64)
            self._ensure_area(position_map_m)
        out = []
        for door in self.doors:
            centre = door.corners.corners_map_m.mean(axis=0)
            normal = door.corners.normal_map
            if position_map_m is None:
                out += [self._face(door.gml_id, centre, normal, side) for side in (1, -1)]
                continue
            if float(np.linalg.norm(centre - position_map_m)) > self.radius_m:
                continue
            ahead_m = float((position_map_m - centre) @ normal)
            if abs(ahead_m) < FACE_SIDE_SIGMAS * position_sigma_m:
                out += [self._face(door.gml_id, centre, normal, side) for side in (1, -1)]
            else:
                out.append(self._face(door.gml_id, centre, normal, 1 if ahead_m >= 0 else -1))
        return out

    def _face(
        self, gml_id: str, centre: np.ndarray, normal: np.ndarray, side: int
    ) -> CandidateDoor:
        key = (gml_id, side)
        if key not in self._cache:
            corners = self.store.opening_corners(gml_id, centre + side * normal)
            door = CandidateDoor(
                gml_id,
                corners.corners_map_m,
                corners.normal_map,
                self._spaces.get(gml_id),
                reveal_m=self.store.opening_reveal_m(gml_id, corners.normal_map),
            )
            # This face is turned to the door's space when a point in front of it, past the
            # doorway's slack, lies in the space.
            ahead = centre + (SPACE_MARGIN_M + FACE_PROBE_M) * corners.normal_map
            door = replace(door, camera_in_space=door.in_space(ahead))
            if self.edge_radius_m is not None:
                door = replace(door, edges_map_m=self.edges_around(door, self.edge_radius_m))
            self._cache[key] = door
        return self._cache[key]

    def edges_around(self, door: CandidateDoor, radius_m: float) -> np.ndarray:
        """Model segments (S×2×3, map) near a door: its own outline and the outlines of the
        other openings (doors, windows) within ``radius_m`` in walls parallel to it, facing the
        same side."""
        centre = door.corners_map_m.mean(axis=0)
        outlines = [door.corners_map_m]
        openings = self.openings
        if self.area_centre_map_m is not None and (
            float(np.linalg.norm(centre - self.area_centre_map_m)) + radius_m > self.area_radius_m
        ):
            # Reaching past the area read: asked of the store.
            try:
                openings = self.store.doors(("Door", "Window"), centre.tolist(), radius_m)
            except StoreError as err:
                raise TrackerError(f"city database {self._db}: {err}") from None
        for opening in openings:
            c = opening.corners.corners_map_m
            if opening.gml_id == door.door_id or np.allclose(c.mean(axis=0), centre, atol=0.05):
                continue
            if float(np.linalg.norm(c.mean(axis=0) - centre)) > radius_m:
                continue
            if float(opening.corners.normal_map @ door.normal_map) < 0.5:
                continue
            outlines.append(c)
        segments = np.concatenate([np.stack([o, np.roll(o, -1, axis=0)], axis=1) for o in outlines])
        room = self._rooms.get(door.door_id)
        if room is not None and door.camera_in_space:
            # Seen from inside its room, the room's wall/floor/ceiling lines pin the yaw that a
            # small, far door quadrilateral leaves loose.
            segments = np.concatenate([segments, self._room_edges(room)])
        return segments

    def room_at(self, position_map_m: np.ndarray) -> str | None:
        """The room (of a door's) whose bounding box holds the position, the smallest if several
        do; None outside every room."""
        position_map_m = np.asarray(position_map_m, np.float64)
        self._ensure_area(position_map_m)
        best, best_volume = None, math.inf
        for door_id, room in self._rooms.items():
            box = self._room_boxes.get(door_id)
            if box is None or not np.all((box[0] <= position_map_m) & (position_map_m <= box[1])):
                continue
            volume = float(np.prod(box[1] - box[0]))
            if volume < best_volume:
                best, best_volume = room, volume
        return best

    def tracking_edges(self, position_map_m: np.ndarray) -> np.ndarray | None:
        """The model edges a camera at the position sees all around (S×2×3, map): the lines of
        the room it stands in, else the facade edges in sight outside; None inside a building
        modelled without rooms."""
        room = self.room_at(position_map_m)
        if room is not None:
            return self._room_edges(room)
        position = np.asarray(position_map_m, np.float64)
        cell = tuple(np.floor(position / FACADE_VIEW_STEP_M).astype(int).tolist())
        if self._facade_view is None or self._facade_view[0] != cell:
            self._facade_view = (cell, self._facade_edges_at(position))
        return self._facade_view[1]

    def _facade_edges_at(self, position_map_m: np.ndarray) -> np.ndarray | None:
        if self._facades is None or (
            np.linalg.norm(self._facades[0][:2] - position_map_m[:2]) > FACADE_REREAD_M
        ):
            try:
                edges = self.store.facade_edges(*position_map_m[:2], FACADE_RADIUS_M)
            except StoreError as err:
                raise TrackerError(f"city database: {err}") from None
            self._facades = (position_map_m.copy(), edges)
        edges = self._facades[1]
        if any(shapely.contains_xy(plan, *position_map_m[:2]) for plan in edges.footprints_map):
            return None
        return visible_facade_edges(edges, position_map_m)

    def _room_edges(self, room_id: str) -> np.ndarray:
        if room_id not in self._room_edge_cache:
            self._room_edge_cache[room_id] = self.store.room_edges(room_id)
        return self._room_edge_cache[room_id]
