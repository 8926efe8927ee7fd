"""Coarse position of the phone in ``map`` (thesis 4.3.1): GNSS outdoors, dead reckoning indoors.

GNSS: fixes (WGS84) are projected into the model CRS with pyproj and shifted by the DB origin.
The thesis's gating: a fix needs >= 4 satellites where the source reports them (and a valid
status), the first 10 good fixes are dropped (start-up inaccuracy), the rest are averaged. As the
user walks, each fix in the average is carried forward by the dead-reckoned displacement since
it was taken, so averaging does not lag. Android's location strategies decide whether a new fix
replaces the current best (significantly newer wins; else more accurate, or newer and not much
less accurate). Height: terrain height from the store + the body height (GNSS heights are
poor); without a terrain model, the fixes' heights averaged like their positions, converted
from ellipsoidal (what receivers report) to the model's heights through the geoid
(``cityar_import.geoid_heights``, ~2 m for German heights). Indoors/outdoors: the position against the buildings' footprints.

When GNSS fixes stop (``gnss_timeout_s``) or the position enters a footprint, the particle filter
of ``pedestrian_dead_reckoning`` starts at the last good GNSS position, replays the steps walked
since that fix, and from then on every step moves it; GNSS takes over again after a few good
fixes outside every footprint.

Every estimate carries a 3×3 covariance (m², map axes).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pyproj
import shapely
from shapely.geometry.base import BaseGeometry

from cityar_import.errors import CityImportError
from cityar_import.geoid_heights import ModelHeights, model_heights
from cityar_import.srs import transformer
from cityar_tracker.errors import TrackerError
from cityar_tracker.position.pedestrian_dead_reckoning import (
    ParticleFilterConfig,
    RoomAt,
    StepDetector,
    StepDetectorConfig,
    WallParticleFilter,
    walking_heading_rad,
)

TerrainHeight = Callable[[float, float], float]
"""(x, y) in map (m) -> terrain z in map (m)."""


@dataclass(frozen=True)
class GnssFix:
    """One receiver fix: WGS84 degrees, altitude (m above the WGS84 ellipsoid), reported horizontal 1-sigma (m, NaN when
    unknown), satellites (None when the source does not say) and whether its status is a fix."""

    stamp_ns: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    horizontal_std_m: float = math.nan
    satellites: int | None = None
    has_fix: bool = True


@dataclass(frozen=True)
class PositionConfig:
    min_satellites: int = 4
    skip_first_fixes: int = 10
    average_fixes: int = 10
    significantly_newer_s: float = 120.0
    significantly_less_accurate_m: float = 200.0
    default_fix_std_m: float = 5.0
    gnss_timeout_s: float = 3.0
    outdoor_fixes_to_leave: int = 3
    body_height_m: float = 1.6
    height_std_m: float = 0.3
    step_position_std_m: float = 0.05  # per metre walked since the newest fix
    # With GNSS gone the user is indoors: particles still outside every footprint lose weight.
    outside_weight_without_gnss: float = 0.2


@dataclass(frozen=True)
class PositionEstimate:
    """``position_map_m`` (3,), ``covariance_m2`` (3, 3), ``source`` 'gnss' or 'pdr', whether it
    is inside a building (its gml:id) and the room (gml:id) the dead reckoning puts it in."""

    stamp_ns: int
    position_map_m: np.ndarray
    covariance_m2: np.ndarray
    source: str
    building_id: str | None
    room_id: str | None

    @property
    def indoor(self) -> bool:
        return self.building_id is not None


def gnss_heights(vertical_srid: int) -> ModelHeights:
    """GNSS ellipsoidal heights -> the model's heights in EPSG:``vertical_srid`` (0: not stated);
    TrackerError when the geoid grid is missing."""
    try:
        return model_heights(vertical_srid)
    except CityImportError as err:
        raise TrackerError(f"position: {err}") from None


def is_better_location(
    new: GnssFix,
    new_std_m: float,
    best: GnssFix | None,
    best_std_m: float,
    config: PositionConfig,
) -> bool:
    """Android's "maintaining a current best estimate" strategy for one provider."""
    if best is None:
        return True
    dt_s = (new.stamp_ns - best.stamp_ns) * 1e-9
    if dt_s > config.significantly_newer_s:
        return True
    if dt_s < -config.significantly_newer_s:
        return False
    delta = new_std_m - best_std_m
    if delta < 0:
        return True
    newer = dt_s > 0
    return newer and delta <= config.significantly_less_accurate_m


class PositionEstimator:
    """Feed ``on_fix`` with GNSS fixes and ``on_imu`` with IMU samples (stamp order per stream);
    each returns a new estimate or None. ``terrain_height`` None: no terrain model, the height
    is the GNSS height converted by ``heights`` (required then)."""

    def __init__(
        self,
        crs: pyproj.CRS | str | int,
        origin_crs_m: Sequence[float],
        terrain_height: TerrainHeight | None,
        footprints: Sequence[tuple[str, BaseGeometry]],
        walls_xy_m: np.ndarray,
        room_at: RoomAt | None = None,
        config: PositionConfig | None = None,
        rng: np.random.Generator | None = None,
        step_config: StepDetectorConfig | None = None,
        particle_config: ParticleFilterConfig | None = None,
        heights: ModelHeights | None = None,
    ) -> None:
        self.c = config or PositionConfig()
        if terrain_height is None and heights is None:
            raise TrackerError("position: without a terrain model the GNSS heights need a geoid")
        self._heights = heights
        # Map z (m) of the fixes in the average window: the height where there is no terrain.
        self._window_z: deque[float] = deque(maxlen=self.c.average_fixes)
        try:
            self._to_crs = transformer("EPSG:4326", crs)
        except pyproj.exceptions.CRSError as err:
            raise TrackerError(f"position: unknown model CRS {crs!r}: {err}") from None
        self._origin = np.asarray(origin_crs_m, np.float64)
        self._terrain = terrain_height
        self._set_footprints(footprints)
        self._steps = StepDetector(step_config)
        self._pf = WallParticleFilter(
            walls_xy_m, rng or np.random.default_rng(0), particle_config, room_at
        )
        self._n_good = 0
        self._best: GnssFix | None = None
        self._best_std = math.inf
        # (fix xy minus the dead-reckoned displacement at its time, its variance)
        self._window: deque[tuple[np.ndarray, float]] = deque(maxlen=self.c.average_fixes)
        self._displacement = np.zeros(2)
        self._steps_since_fix: list[tuple[int, float, float]] = []
        self._walked_since_fix_m = 0.0
        self._last_fix_ns: int | None = None
        self._last_good_fix_ns: int | None = None
        self._gnss_xy: np.ndarray | None = None
        self._gnss_var = 0.0
        self._pdr = False
        self._outside_fixes = 0
        self._heading: float | None = None

    def _set_footprints(self, footprints: Sequence[tuple[str, BaseGeometry]]) -> None:
        self._footprint_ids = [fid for fid, _ in footprints]
        self._footprints = np.array([shapely.force_2d(g) for _, g in footprints], dtype=object)
        shapely.prepare(self._footprints)

    def replace_plan(
        self, footprints: Sequence[tuple[str, BaseGeometry]], walls_xy_m: np.ndarray
    ) -> None:
        """The footprints and walls (map xy, m) from now on, for a plan read by area as the
        user moves (store_estimator.py); the estimate and its particles carry on."""
        self._set_footprints(footprints)
        self._pf.replace_walls(walls_xy_m)

    @property
    def mode(self) -> str:
        return "pdr" if self._pdr else "gnss"

    def fix_to_map(self, fix: GnssFix) -> np.ndarray:
        """A fix's horizontal position in map (m)."""
        x, y = self._to_crs.transform(fix.lon_deg, fix.lat_deg)
        return np.array([x, y]) - self._origin[:2]

    def building_at(self, xy_m: np.ndarray) -> str | None:
        if self._footprints.size == 0:
            return None
        inside = shapely.contains_xy(self._footprints, float(xy_m[0]), float(xy_m[1]))
        hits = np.flatnonzero(inside)
        return self._footprint_ids[int(hits[0])] if hits.size else None

    def _inside_mask(self, xy: np.ndarray) -> np.ndarray:
        inside = np.zeros(len(xy), bool)
        for footprint in self._footprints:
            inside |= shapely.contains_xy(footprint, xy[:, 0], xy[:, 1])
        return inside

    def _clearly_inside(self, xy_m: np.ndarray) -> bool:
        """Inside a footprint by more than the GNSS standard deviation."""
        if self._footprints.size == 0:
            return False
        point = shapely.Point(float(xy_m[0]), float(xy_m[1]))
        margin = math.sqrt(self._gnss_var)
        return any(
            shapely.contains_xy(f, point.x, point.y) and f.boundary.distance(point) > margin
            for f in self._footprints
        )

    def on_fix(self, fix: GnssFix) -> PositionEstimate | None:
        if not fix.has_fix or not (math.isfinite(fix.lat_deg) and math.isfinite(fix.lon_deg)):
            return None
        if fix.satellites is not None and fix.satellites < self.c.min_satellites:
            return None
        self._n_good += 1
        self._last_good_fix_ns = fix.stamp_ns
        if self._n_good <= self.c.skip_first_fixes:
            return None
        std = (
            fix.horizontal_std_m
            if math.isfinite(fix.horizontal_std_m)
            else self.c.default_fix_std_m
        )
        if not is_better_location(fix, std, self._best, self._best_std, self.c):
            return None
        self._best, self._best_std = fix, std
        xy = self.fix_to_map(fix)
        if self._pdr:
            if self.building_at(xy) is not None:
                self._outside_fixes = 0
                return None
            self._outside_fixes += 1
            if self._outside_fixes < self.c.outdoor_fixes_to_leave:
                return None
            self._pdr = False
            self._window.clear()
            self._window_z.clear()
        self._window.append((xy - self._displacement, std * std))
        if self._terrain is None and math.isfinite(fix.alt_m):
            assert self._heights is not None  # checked in __init__
            model_m = self._heights.model_height_m(fix.lat_deg, fix.lon_deg, fix.alt_m)
            self._window_z.append(float(model_m) - float(self._origin[2]))
        self._last_fix_ns = fix.stamp_ns
        self._steps_since_fix.clear()
        self._walked_since_fix_m = 0.0
        shifted = np.array([w[0] for w in self._window])
        self._gnss_xy = shifted.mean(axis=0)
        # GNSS errors are correlated over tens of seconds: averaging does not shrink them.
        self._gnss_var = float(np.mean([w[1] for w in self._window]))
        if self._clearly_inside(self._gnss_xy + self._displacement):
            self._enter_pdr()
            return self._pdr_estimate(fix.stamp_ns)
        return self._gnss_estimate(fix.stamp_ns)

    def on_imu(self, stamp_ns: int, accel_mps2, quat_map_from_imu) -> PositionEstimate | None:
        """An IMU sample with the orientation filter's orientation (wxyz, phone_imu in map)."""
        step = self._steps.update(stamp_ns, accel_mps2)
        if step is None:
            return None
        heading = walking_heading_rad(quat_map_from_imu)
        self._displacement += step.length_m * np.array([math.cos(heading), math.sin(heading)])
        if self._pdr:
            gnss_gone = (
                self._last_good_fix_ns is None
                or (stamp_ns - self._last_good_fix_ns) * 1e-9 > self.c.gnss_timeout_s
            )
            self._pf.step(step.length_m, heading, self._indoor_likelihood if gnss_gone else None)
            return self._pdr_estimate(stamp_ns)
        self._steps_since_fix.append((stamp_ns, step.length_m, heading))
        self._walked_since_fix_m += step.length_m
        if self._gnss_xy is None:
            return None
        lost = (stamp_ns - (self._last_fix_ns or stamp_ns)) * 1e-9 > self.c.gnss_timeout_s
        if lost or self._clearly_inside(self._gnss_xy + self._displacement):
            self._enter_pdr()
            return self._pdr_estimate(stamp_ns)
        return self._gnss_estimate(stamp_ns)

    def _enter_pdr(self) -> None:
        """Start the particles at the last good GNSS position and replay the steps since."""
        assert self._gnss_xy is not None
        displacement_at_fix = self._displacement - sum(
            (
                length * np.array([math.cos(h), math.sin(h)])
                for _, length, h in self._steps_since_fix
            ),
            np.zeros(2),
        )
        start = self._gnss_xy + displacement_at_fix
        # Known to be outside at the last fix: the user must come in through a door, so no
        # particle may start inside a building.
        outside_at_fix = self.building_at(start) is None
        self._pf.start(
            start,
            math.sqrt(self._gnss_var),
            (lambda xy: ~self._inside_mask(xy)) if outside_at_fix else None,
        )
        for _, length, heading in self._steps_since_fix:
            self._pf.step(length, heading)
        self._steps_since_fix.clear()
        self._pdr = True
        self._outside_fixes = 0

    def _indoor_likelihood(self, xy: np.ndarray) -> np.ndarray:
        if self._footprints.size == 0:
            return np.ones(len(xy))
        return np.where(self._inside_mask(xy), 1.0, self.c.outside_weight_without_gnss)

    def _height(self, xy: np.ndarray) -> float:
        if self._terrain is not None:
            return float(self._terrain(float(xy[0]), float(xy[1]))) + self.c.body_height_m
        if self._window_z:
            return float(np.mean(self._window_z))  # the receiver's own height, no body height
        return self.c.body_height_m

    def _gnss_estimate(self, stamp_ns: int) -> PositionEstimate:
        assert self._gnss_xy is not None
        xy = self._gnss_xy + self._displacement
        var_h = self._gnss_var + (self.c.step_position_std_m * self._walked_since_fix_m) ** 2
        cov = np.diag([var_h, var_h, self.c.height_std_m**2])
        position = np.array([xy[0], xy[1], self._height(xy)])
        return PositionEstimate(stamp_ns, position, cov, "gnss", self.building_at(xy), None)

    def _pdr_estimate(self, stamp_ns: int) -> PositionEstimate:
        est = self._pf.estimate()
        cov = np.zeros((3, 3))
        cov[:2, :2] = est.covariance_m2 + np.eye(2) * 0.01
        cov[2, 2] = self.c.height_std_m**2
        xy = est.position_xy_m
        position = np.array([xy[0], xy[1], self._height(xy)])
        return PositionEstimate(stamp_ns, position, cov, "pdr", self.building_at(xy), est.room_id)

    @property
    def reseeds(self) -> int:
        """How often every particle died and the filter was reseeded."""
        return self._pf.reseeds
