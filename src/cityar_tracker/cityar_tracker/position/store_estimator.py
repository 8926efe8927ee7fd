"""A ``PositionEstimator`` on the city DB: its frame (origin, CRS), terrain height, building
footprints, wall segments with the doors cut out, and the room at a point.

By area: the footprints and walls are those of the buildings within ``radius_m + margin_m`` of
where the user was (``FloorPlan``), read again around the new position once the user is more
than ``margin_m`` from there. Everything the estimator asks of them lies within ``radius_m`` of
its position (the particle cloud, the fix, a step), so its answers are those of reading every
building of the database, at the cost of the buildings nearby (never a city's at start).

All positions in ``map`` (m).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from shapely.geometry.base import BaseGeometry

from cityar_store.errors import StoreError
from cityar_tracker.errors import TrackerError
from cityar_tracker.position.pedestrian_dead_reckoning import cut_openings
from cityar_tracker.position.position_estimator import (
    GnssFix,
    PositionConfig,
    PositionEstimate,
    PositionEstimator,
)

if TYPE_CHECKING:
    from cityar_store.city_store import CityStore


# The estimator's reach (m) around its position: the particles seeded at 3σ of a poor fix (a
# σ of 30 m), and the fix itself. How far (m) the user moves before the plan is read again.
PLAN_RADIUS_M = 100.0
PLAN_MARGIN_M = 50.0
# A door this far (m) past the area read may still cut a wall inside it: half a wide door.
DOOR_REACH_M = 5.0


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


@dataclass(frozen=True)
class FloorPlan:
    """The buildings read around ``centre_map_m`` (map xy, m) within ``reach_m`` (m): their
    footprints (gml:id, map xy outline), wall segments (S×2×2, map xy, m) with the doors cut
    out, and how many doors were cut."""

    centre_map_m: np.ndarray
    reach_m: float
    footprints: list[tuple[str, BaseGeometry]]
    walls_xy_m: np.ndarray
    n_doors: int

    def covers(self, points_map_m: np.ndarray, radius_m: float) -> bool:
        """Whether everything within ``radius_m`` of each point (map xy, m) was read."""
        distances = np.linalg.norm(points_map_m - self.centre_map_m, axis=1)
        return bool(np.all(distances + radius_m <= self.reach_m))


def read_floor_plan(store: CityStore, centre_map_m: np.ndarray, reach_m: float) -> FloorPlan:
    """The buildings with a point within ``reach_m`` (m) of the map position (x, y), and the
    doors (Door) whose centre is within reach of their walls there; StoreError from the store."""
    x_m, y_m = float(centre_map_m[0]), float(centre_map_m[1])
    ids = store.buildings_near(x_m, y_m, reach_m)
    # An empty list asks the store for every footprint.
    found = store.footprints(ids) if ids else []
    footprints = [(f.building_id, f.polygon_map) for f in found]
    walls = [store.wall_segments(bid) for bid, _ in footprints]
    walls_xy = np.concatenate(walls) if walls else np.zeros((0, 2, 2))
    # The store finds doors within a 3D radius: one reaching over the model's whole height
    # finds every door within the horizontal one, which then sorts them.
    door_reach_m = reach_m + DOOR_REACH_M
    min_z_m, max_z_m = float(store.bbox_model_m[2]), float(store.bbox_model_m[5])
    z_m = 0.5 * (min_z_m + max_z_m) - float(store.origin_model_m[2])
    near = store.doors(
        ("Door",), [x_m, y_m, z_m], math.hypot(door_reach_m, 0.5 * (max_z_m - min_z_m))
    )
    corners = [
        d.corners.corners_map_m
        for d in near
        if math.hypot(*(d.corners.corners_map_m.mean(axis=0)[:2] - [x_m, y_m])) <= door_reach_m
    ]
    doors = door_sills_xy(corners)
    return FloorPlan(
        np.array([x_m, y_m]), reach_m, footprints, cut_openings(walls_xy, doors), len(doors)
    )


class PositionEstimatorByArea(PositionEstimator):
    """A PositionEstimator whose footprints and walls are read from the store by area (module
    docstring): before each fix and IMU sample, around the fix and the last estimate.
    ``plan``: the area read last (None before the first fix); ``on_read`` is called with each
    plan read. A store that fails mid-way raises TrackerError naming the database."""

    def __init__(
        self,
        store: CityStore,
        config: PositionConfig,
        rng: np.random.Generator | None,
        radius_m: float = PLAN_RADIUS_M,
        margin_m: float = PLAN_MARGIN_M,
        on_read: Callable[[FloorPlan], None] | None = None,
    ) -> None:
        if store.srid <= 0:
            raise TrackerError(f"{store.path} has no CRS (srid); re-import it with one")
        if not (radius_m > 0 and margin_m > 0):
            raise TrackerError(f"plan radius ({radius_m} m) and margin ({margin_m} m) must be > 0")
        terrain = TerrainFromStore(store)
        super().__init__(
            f"EPSG:{store.srid}",
            store.origin_model_m,
            terrain,
            [],
            np.zeros((0, 2, 2)),
            RoomFromStore(store, terrain, config.body_height_m),
            config,
            rng,
        )
        self._store = store
        self.radius_m = radius_m
        self.margin_m = margin_m
        self.plan: FloorPlan | None = None
        self._on_read = on_read
        self._last_xy_m: np.ndarray | None = None

    def on_fix(self, fix: GnssFix) -> PositionEstimate | None:
        # A fix the estimator drops (no fix, too few satellites) moves no area.
        usable = fix.has_fix and (fix.satellites is None or fix.satellites >= self.c.min_satellites)
        xy_m = self.fix_to_map(fix) if usable else np.full(2, math.nan)
        if np.all(np.isfinite(xy_m)):
            self._cover(xy_m)
        return self._remember(super().on_fix(fix))

    def on_imu(self, stamp_ns: int, accel_mps2, quat_map_from_imu) -> PositionEstimate | None:
        if self._last_xy_m is not None:
            self._cover()
        return self._remember(super().on_imu(stamp_ns, accel_mps2, quat_map_from_imu))

    def _remember(self, estimate: PositionEstimate | None) -> PositionEstimate | None:
        if estimate is not None:
            self._last_xy_m = estimate.position_map_m[:2].copy()
        return estimate

    def _cover(self, fix_xy_m: np.ndarray | None = None) -> None:
        """Read the plan around the fix and the last estimate unless the one read covers them;
        two far apart (a fix jumping) are read as one area holding both."""
        points = np.array([p for p in (fix_xy_m, self._last_xy_m) if p is not None])
        if self.plan is not None and self.plan.covers(points, self.radius_m):
            return
        centre = points.mean(axis=0)
        spread_m = float(np.linalg.norm(points - centre, axis=1).max())
        try:
            plan = read_floor_plan(
                self._store, centre, self.radius_m + max(self.margin_m, spread_m)
            )
        except StoreError as err:
            raise TrackerError(f"city database {self._store.path}: {err}") from None
        self.replace_plan(plan.footprints, plan.walls_xy_m)
        self.plan = plan
        if self._on_read is not None:
            self._on_read(plan)
