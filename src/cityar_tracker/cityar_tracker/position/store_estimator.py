"""A ``PositionEstimator`` on the city DB: its frame (origin, CRS), terrain height, building
footprints, wall segments with the doors cut out, and the room at a point.

All positions in ``map`` (m).
"""

from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING

import numpy as np

from cityar_store.errors import StoreError
from cityar_tracker.errors import TrackerError
from cityar_tracker.position.pedestrian_dead_reckoning import cut_openings
from cityar_tracker.position.position_estimator import PositionConfig, PositionEstimator

if TYPE_CHECKING:
    from cityar_store.city_store import CityStore


def door_sills_xy(corners_map_m: list[np.ndarray]) -> np.ndarray:
    """Each door's bottom edge in map xy (D, 2, 2) from its 4 corners (map, m)."""
    sills = []
    for corners in corners_map_m:
        c = np.asarray(corners, np.float64).reshape(-1, 3)
        low = c[np.argsort(c[:, 2])[:2], :2]
        sills.append(low)
    return np.asarray(sills, np.float64).reshape(-1, 2, 2)


class TerrainFromStore:
    """Terrain height (map z, m) under a map point (x, y in m). Where the store has no terrain
    near, the last height found (0 before any): the user walked there from known ground."""

    def __init__(self, store: CityStore) -> None:
        self._store = store
        self._last_z_m = 0.0

    def __call__(self, x_m: float, y_m: float) -> float:
        with contextlib.suppress(StoreError):
            self._last_z_m = self._store.terrain_height(x_m, y_m).terrain_z_map_m
        return self._last_z_m


class RoomFromStore:
    """The gml:id of the room holding a person at map (x, y) (m): the store's decision at the
    terrain height plus ``body_height_m`` (m); None in no room or outside every city model."""

    def __init__(self, store: CityStore, terrain: TerrainFromStore, body_height_m: float) -> None:
        self._store = store
        self._terrain = terrain
        self._body_height_m = body_height_m

    def __call__(self, x_m: float, y_m: float) -> str | None:
        z_m = self._terrain(x_m, y_m) + self._body_height_m
        try:
            decision = self._store.decide((x_m, y_m, z_m), in_map_frame=True)
        except StoreError:
            return None
        return decision.room.gml_id if decision.room is not None else None


def estimator_from_store(
    store: CityStore, config: PositionConfig, rng: np.random.Generator | None
) -> tuple[PositionEstimator, int, int, int]:
    """A PositionEstimator on a CityStore, with its numbers of footprints, wall segments (after
    the doors are cut out) and doors. TrackerError for a DB without a CRS."""
    if store.srid <= 0:
        raise TrackerError(f"{store.path} has no CRS (srid); re-import it with one")
    footprints = [(f.building_id, f.polygon_map) for f in store.footprints()]
    walls = [store.wall_segments(bid) for bid, _ in footprints]
    walls_xy = np.concatenate(walls) if walls else np.zeros((0, 2, 2))
    doors = door_sills_xy([d.corners.corners_map_m for d in store.doors()])
    walls_xy = cut_openings(walls_xy, doors)
    terrain = TerrainFromStore(store)
    estimator = PositionEstimator(
        f"EPSG:{store.srid}",
        store.origin_model_m,
        terrain,
        footprints,
        walls_xy,
        RoomFromStore(store, terrain, config.body_height_m),
        config,
        rng,
    )
    return estimator, len(footprints), len(walls_xy), len(doors)
