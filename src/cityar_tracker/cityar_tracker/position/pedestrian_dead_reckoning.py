"""Indoor pedestrian dead reckoning (thesis 4.3.1 after [205]): steps, step length, heading, and a
particle filter whose particles die when they walk through the model's walls.

- ``StepDetector``: a step is a peak of the low-passed accelerometer norm above gravity, at least
  ``min_interval_s`` after the previous one; orientation-free, so any phone pose works.
- Step length: Weinberg's model ``K * (a_max - a_min) ** 0.25`` over the step's window.
- ``walking_heading_rad``: the direction the phone faces, from the orientation filter: the sum of
  the horizontal projections of the phone's +y (flat, texting) and -z (upright, camera ahead) axes.
- ``WallParticleFilter``: particles carry a persistent step-length scale and heading bias, move
  per step with noise, and die when their move crosses a wall segment (2D, ``map``); the room
  the user is in is the room that holds the most particle weight.

Frames: positions in ``map`` xy (m), headings counter-clockwise from grid East (rad).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

GRAVITY_MPS2 = 9.80665
RoomAt = Callable[[float, float], "str | None"]
"""(x, y) in map (m) -> the gml:id of the room holding that point, or None."""


@dataclass(frozen=True)
class Step:
    """A detected step: its stamp (ns) and length (m)."""

    stamp_ns: int
    length_m: float


@dataclass(frozen=True)
class StepDetectorConfig:
    lowpass_tau_s: float = 0.06
    min_peak_mps2: float = 1.0  # above gravity
    min_interval_s: float = 0.3
    weinberg_k: float = 0.42  # per user (typically 0.41-0.48); particles carry a scale spread
    min_length_m: float = 0.2
    max_length_m: float = 1.2


class StepDetector:
    """Online step detection on the accelerometer norm (m/s², any frame)."""

    def __init__(self, config: StepDetectorConfig | None = None) -> None:
        self.c = config or StepDetectorConfig()
        self._lp: float | None = None
        self._last_ns: int | None = None
        self._prev = self._prev2 = GRAVITY_MPS2
        self._prev_ns = 0
        self._win_min = math.inf
        self._win_max = -math.inf
        self._last_step_ns: int | None = None

    def update(self, stamp_ns: int, accel_mps2) -> Step | None:
        a = math.sqrt(sum(float(v) * float(v) for v in accel_mps2))
        if not math.isfinite(a):
            return None
        if self._lp is None or self._last_ns is None:
            self._lp = a
        else:
            dt_s = max((stamp_ns - self._last_ns) * 1e-9, 0.0)
            alpha = dt_s / (self.c.lowpass_tau_s + dt_s)
            self._lp += alpha * (a - self._lp)
        self._last_ns = stamp_ns
        lp = self._lp
        self._win_min = min(self._win_min, lp)
        self._win_max = max(self._win_max, lp)
        step = None
        # The previous sample is a local maximum above the threshold: a heel strike.
        is_peak = self._prev > self._prev2 and self._prev >= lp
        if is_peak and self._prev - GRAVITY_MPS2 > self.c.min_peak_mps2:
            since = (
                math.inf
                if self._last_step_ns is None
                else (self._prev_ns - self._last_step_ns) * 1e-9
            )
            if since >= self.c.min_interval_s:
                swing = max(self._win_max - self._win_min, 0.0)
                length = self.c.weinberg_k * swing**0.25
                length = min(max(length, self.c.min_length_m), self.c.max_length_m)
                step = Step(self._prev_ns, length)
                self._last_step_ns = self._prev_ns
                self._win_min, self._win_max = lp, lp
        self._prev2, self._prev, self._prev_ns = self._prev, lp, stamp_ns
        return step


def walking_heading_rad(quat_map_from_imu) -> float:
    """Heading (rad, ccw from grid East) the phone faces, from its orientation (wxyz)."""
    w, x, y, z = (float(v) for v in quat_map_from_imu)
    # Columns of the rotation matrix: phone +y and phone z in map.
    y_axis = (2 * (x * y - w * z), 1 - 2 * (x * x + z * z))
    z_axis = (2 * (x * z + w * y), 2 * (y * z - w * x))
    fx, fy = y_axis[0] - z_axis[0], y_axis[1] - z_axis[1]
    return math.atan2(fy, fx)


def segments_cross(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """For moves p→q (N, 2) and walls a→b (W, 2): (N,) True where a move crosses any wall."""
    if a.size == 0:
        return np.zeros(len(p), bool)

    def orient(u, v, w):
        return (v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1]) - (v[..., 1] - u[..., 1]) * (
            w[..., 0] - u[..., 0]
        )

    P, Q = p[:, None, :], q[:, None, :]
    A, B = a[None, :, :], b[None, :, :]
    d1, d2 = orient(A, B, P), orient(A, B, Q)
    d3, d4 = orient(P, Q, A), orient(P, Q, B)
    return np.any((d1 * d2 < 0) & (d3 * d4 < 0), axis=1)


def cut_openings(
    walls_xy_m: np.ndarray, openings_xy_m: np.ndarray, tolerance_m: float = 0.35
) -> np.ndarray:
    """Walls (S, 2, 2) minus door spans (D, 2, 2: a door's bottom edge in map xy), so particles
    can walk through doors: the part of a wall that runs along a door's line (within
    ``tolerance_m`` and 15 degrees) and lies inside its span is removed, and so is any wall piece
    wholly inside the door's span and tolerance (frames, thin reveals). Returns (S', 2, 2)."""
    pieces = [np.asarray(w, np.float64) for w in np.asarray(walls_xy_m).reshape(-1, 2, 2)]
    cos_parallel = math.cos(math.radians(15.0))
    for d0, d1 in np.asarray(openings_xy_m, np.float64).reshape(-1, 2, 2):
        length = float(np.hypot(*(d1 - d0)))
        if length < 1e-6:
            continue
        axis = (d1 - d0) / length
        normal = np.array([-axis[1], axis[0]])
        kept = []
        for w in pieces:
            off = (w - d0) @ normal
            along = (w - d0) @ axis
            if np.abs(off).max() > tolerance_m:
                kept.append(w)
                continue
            if along.min() >= -1e-9 and along.max() <= length + 1e-9:
                continue  # inside the opening: a frame or reveal
            wall_len = float(np.hypot(*(w[1] - w[0])))
            if abs(along[1] - along[0]) < cos_parallel * wall_len:
                kept.append(w)  # crosses the door's line at an angle: not part of the opening
                continue

            def at(s_along: float, w=w, along=along) -> np.ndarray:
                return w[0] + (s_along - along[0]) / (along[1] - along[0]) * (w[1] - w[0])

            lo, hi = float(along.min()), float(along.max())
            if lo < 0.0:
                kept.append(np.array([at(lo), at(min(0.0, hi))]))
            if hi > length:
                kept.append(np.array([at(max(length, lo)), at(hi)]))
        pieces = kept
    return np.asarray(pieces, np.float64).reshape(-1, 2, 2)


@dataclass(frozen=True)
class ParticleFilterConfig:
    n_particles: int = 1000
    length_scale_std: float = 0.10  # persistent per particle
    length_noise_m: float = 0.05
    heading_bias_std_rad: float = math.radians(6.0)  # persistent per particle
    heading_noise_rad: float = math.radians(4.0)
    roughening_m: float = 0.03
    reseed_std_m: float = 1.5


@dataclass(frozen=True)
class PdrEstimate:
    """Weighted mean position (2,) and covariance (2, 2) in map xy (m), and the room id."""

    position_xy_m: np.ndarray
    covariance_m2: np.ndarray
    room_id: str | None
    alive_fraction: float


class WallParticleFilter:
    """Particles walking the user's steps; a move through a wall kills the particle."""

    def __init__(
        self,
        walls_xy_m: np.ndarray,
        rng: np.random.Generator,
        config: ParticleFilterConfig | None = None,
        room_at: RoomAt | None = None,
    ) -> None:
        self.c = config or ParticleFilterConfig()
        self.replace_walls(walls_xy_m)
        self.rng = rng
        self.room_at = room_at
        self.xy = np.zeros((0, 2))
        self.weights = np.zeros(0)
        self.reseeds = 0
        self._room_cache: dict[tuple[int, int], str | None] = {}

    def replace_walls(self, walls_xy_m: np.ndarray) -> None:
        """The walls (S, 2, 2, map xy, m) the particles die in from now on; they keep walking."""
        w = np.asarray(walls_xy_m, np.float64).reshape(-1, 2, 2)
        self._a, self._b = w[:, 0, :], w[:, 1, :]

    def start(
        self,
        position_xy_m,
        std_m: float,
        allowed: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        """Seed the particles around a position (the last good GNSS fix) with std ``std_m``;
        ``allowed`` (map xy (N, 2) -> bool (N,)) rejects seeds where the user cannot be."""
        n = self.c.n_particles
        centre = np.asarray(position_xy_m, np.float64)
        xy = centre[None, :] + self.rng.normal(0.0, std_m, (n, 2))
        if allowed is not None:
            for _ in range(10):
                bad = ~np.asarray(allowed(xy), bool)
                if not bad.any():
                    break
                xy[bad] = centre[None, :] + self.rng.normal(0.0, std_m, (int(bad.sum()), 2))
        self.xy = xy
        self._scale = 1.0 + self.rng.normal(0.0, self.c.length_scale_std, n)
        self._bias = self.rng.normal(0.0, self.c.heading_bias_std_rad, n)
        self.weights = np.full(n, 1.0 / n)

    @property
    def started(self) -> bool:
        return self.xy.size > 0

    def step(
        self,
        length_m: float,
        heading_rad: float,
        likelihood: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        """Move every particle one step; particles crossing a wall die; ``likelihood`` (map xy
        (N, 2) -> (N,) weights) may weigh the moved particles further; resample."""
        n = self.xy.shape[0]
        length = length_m * self._scale + self.rng.normal(0.0, self.c.length_noise_m, n)
        heading = heading_rad + self._bias + self.rng.normal(0.0, self.c.heading_noise_rad, n)
        new_xy = self.xy + np.stack([np.cos(heading), np.sin(heading)], 1) * length[:, None]
        dead = segments_cross(self.xy, new_xy, self._a, self._b)
        weights = np.where(dead, 0.0, self.weights)
        if likelihood is not None:
            weights = weights * likelihood(new_xy)
        total = weights.sum()
        if total <= 0.0:
            # Every particle hit a wall: the heading or the start was off. Reseed around the
            # last cloud's mean rather than give up (counted, so a user can see it happen).
            self.reseeds += 1
            centre = np.average(self.xy, axis=0, weights=self.weights)
            self.start(centre, self.c.reseed_std_m)
            return
        self.xy = new_xy
        self.weights = weights / total
        n_eff = 1.0 / float(np.sum(self.weights**2))
        if n_eff < 0.5 * n:
            self._resample()

    def _resample(self) -> None:
        n = self.weights.size
        positions = (self.rng.random() + np.arange(n)) / n
        idx = np.minimum(np.searchsorted(np.cumsum(self.weights), positions), n - 1)
        drawn = self.xy[idx]
        rough = drawn + self.rng.normal(0.0, self.c.roughening_m, (n, 2))
        # Roughening must not carry a particle through a wall either.
        through = segments_cross(drawn, rough, self._a, self._b)
        self.xy = np.where(through[:, None], drawn, rough)
        self._scale = self._scale[idx]
        self._bias = self._bias[idx]
        self.weights = np.full(n, 1.0 / n)

    def _room_vote(self, cell_m: float = 0.25, mass: float = 0.95, max_cells: int = 40):
        """The room holding the most particle weight. Particles are binned on a grid and the
        room is looked up once per cell (cached: rooms do not move), heaviest cells first."""
        assert self.room_at is not None
        cells = np.floor(self.xy / cell_m).astype(np.int64)
        keys, inverse = np.unique(cells, axis=0, return_inverse=True)
        cell_weight = np.bincount(inverse.ravel(), weights=self.weights, minlength=len(keys))
        votes: dict[str | None, float] = {}
        covered = 0.0
        for k in np.argsort(-cell_weight)[:max_cells]:
            key = (int(keys[k, 0]), int(keys[k, 1]))
            if key not in self._room_cache:
                centre = (np.array(key) + 0.5) * cell_m
                self._room_cache[key] = self.room_at(float(centre[0]), float(centre[1]))
            room = self._room_cache[key]
            votes[room] = votes.get(room, 0.0) + float(cell_weight[k])
            covered += float(cell_weight[k])
            if covered >= mass:
                break
        return max(votes.items(), key=lambda kv: kv[1])[0]

    def estimate(self) -> PdrEstimate:
        mean = np.average(self.xy, axis=0, weights=self.weights)
        d = self.xy - mean
        cov = (d * self.weights[:, None]).T @ d
        room = self._room_vote() if self.room_at is not None else None
        alive = float(np.mean(self.weights > 0))
        return PdrEstimate(mean, cov, room, alive)
