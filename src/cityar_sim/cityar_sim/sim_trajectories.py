"""Hand-held, standing and tripod motions of the phone for the simulator's scenarios.

Each scenario is an analytic, smooth motion of the camera (position, a point it looks at, roll)
sampled at ``IMU_TRUTH_RATE_HZ`` into a :class:`CameraPath`; the phone_imu pose follows from the
mounting ``t_cam_from_imu`` (a parameter, see :mod:`cityar_sim.phone_camera`). Times are
seconds from the recording's start; all frames are ``map`` (m).

The door scenarios stand in a room (an LOD4 room on the camera's side of the door) or outdoors:
an exterior door (no room behind it, or a room only on its other side) is filmed from the side
its outward normal points to, never from inside its empty building, and an outdoor camera keeps
``WALL_MARGIN_M`` out of every building's footprint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline
from shapely.geometry.base import BaseGeometry

from cityar_sim.errors import SimulationError
from cityar_sim.phone_sensors import Trajectory
from cityar_sim.sim_world import SimDoor, SimRoom, SimWorld

# Truth sampling of the motion; the sensor models resample it (IMU 200 Hz, mag 50 Hz, GNSS 1 Hz).
IMU_TRUTH_RATE_HZ = 400.0
# Thesis 5.3: doors at 3-9 m, angles up to 70°.
DOOR_DISTANCE_RANGE_M = (3.0, 9.0)
MAX_ANGLE_DEG = 70.0
EYE_HEIGHT_RANGE_M = (1.4, 1.7)
# A margin kept from walls for camera positions (m).
WALL_MARGIN_M = 0.4
# An exterior door's outward side is used only where this far (m) in front of the door is outside
# every footprint: past a reveal, so the door does not open into a courtyard or a recess.
OUTSIDE_PROBE_M = 1.0
# Where a building stands in the way of an outdoor camera, its angle to the door's normal is
# scaled by the first of these that clears every footprint (the mirror image first: the other
# way round the door keeps the angle); 0 is the straight line that ``free_m`` keeps clear.
ANGLE_SCALES = (1.0, -1.0, 0.75, -0.75, 0.5, -0.5, 0.25, -0.25, 0.0)


@dataclass(frozen=True)
class CameraPath:
    """The truth: ``t_s`` (N,), camera position (N, 3) and ``r_map_from_cam`` (N rotations)."""

    t_s: np.ndarray
    position_map_m: np.ndarray
    r_map_from_cam: Rotation

    @property
    def duration_s(self) -> float:
        """Length of the path (s)."""
        return float(self.t_s[-1] - self.t_s[0])

    def t_map_from_cam(self, t_s: np.ndarray) -> np.ndarray:
        """4×4 camera poses (M, 4, 4) at the times ``t_s`` (s), interpolated smoothly."""
        t = np.atleast_1d(np.asarray(t_s, np.float64))
        pos = CubicSpline(self.t_s, self.position_map_m, axis=0)(t)
        rot = RotationSpline(self.t_s, self.r_map_from_cam)(t)
        out = np.tile(np.eye(4), (t.size, 1, 1))
        out[:, :3, :3] = rot.as_matrix()
        out[:, :3, 3] = pos
        return out

    def imu_trajectory(self, t_cam_from_imu: np.ndarray) -> Trajectory:
        """The phone_imu truth for the sensor models (camera and IMU share the origin)."""
        r_cam_from_imu = Rotation.from_matrix(np.asarray(t_cam_from_imu)[:3, :3])
        r_map_from_imu = self.r_map_from_cam * r_cam_from_imu
        q = r_map_from_imu.as_quat(scalar_first=True)
        # One hemisphere throughout: quaternion sign flips are not motion.
        flips = np.cumsum(np.r_[0, (np.einsum("ij,ij->i", q[1:], q[:-1]) < 0).astype(int)]) % 2
        q[flips == 1] *= -1
        return Trajectory(self.t_s, self.position_map_m.copy(), q)


def look_rotation(forward_map: np.ndarray, roll_rad: np.ndarray) -> Rotation:
    """``r_map_from_cam`` of cameras looking along ``forward_map`` (N, 3), image up ≈ map +z,
    rolled by ``roll_rad`` (N,) about the view axis."""
    z = forward_map / np.linalg.norm(forward_map, axis=1, keepdims=True)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    r = Rotation.from_matrix(np.stack([x, y, z], axis=2))
    return r * Rotation.from_rotvec(np.outer(roll_rad, [0.0, 0.0, 1.0]))


def _smoothstep(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (s * (6.0 * s - 15.0) + 10.0)


def _wobble(rng: np.random.Generator, t: np.ndarray, amplitude: float, f_lo: float, f_hi: float):
    """A smooth random signal: a few sinusoids (amplitude is the rough peak)."""
    out = np.zeros_like(t)
    for _ in range(4):
        f = rng.uniform(f_lo, f_hi)
        out += np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi)) * amplitude / 2.5
    return out


def _times(duration_s: float) -> np.ndarray:
    return np.arange(round(duration_s * IMU_TRUTH_RATE_HZ) + 1) / IMU_TRUTH_RATE_HZ


@dataclass(frozen=True)
class DoorView:
    """A door and the side a camera may stand on: ``side_normal_map`` points into the free
    space, ``free_m`` (m) is how far it is free along it, ``room`` the room on that side (None:
    outdoors), ``keep_out_map`` what an outdoor camera stays out of (every footprint grown by
    ``WALL_MARGIN_M``, map xy; None in a room, whose box bounds the camera instead),
    ``right_map`` the viewer's right when facing the door."""

    door: SimDoor
    side_normal_map: np.ndarray
    free_m: float
    room: SimRoom | None
    keep_out_map: BaseGeometry | None = None

    @property
    def right_map(self) -> np.ndarray:
        """Unit horizontal vector to the right of a viewer facing the door."""
        r = np.cross(-self.side_normal_map, [0.0, 0.0, 1.0])
        return r / np.linalg.norm(r)

    @property
    def floor_z_m(self) -> float:
        """Height of the door's bottom (m, map)."""
        return float(self.door.corners_map_m[:, 2].min())

    def position(self, distance_m, angle_rad, height_m) -> np.ndarray:
        """Camera positions (N, 3) at a distance and an angle from the door's normal."""
        d = np.asarray(distance_m, float)
        a = np.asarray(angle_rad, float)
        c = self.door.centre_map_m
        p = (
            c[None, :2]
            + (d * np.cos(a))[:, None] * self.side_normal_map[None, :2]
            + (d * np.sin(a))[:, None] * self.right_map[None, :2]
        )
        z = self.floor_z_m + np.asarray(height_m, float)
        return np.c_[p, np.broadcast_to(z, d.shape)]

    def clamp(self, points_map_m: np.ndarray) -> np.ndarray:
        """Keep the N×3 positions (m, map) in the free space: inside the room less a wall margin
        in a room; outdoors, each one in ``keep_out_map`` is turned about the door to the first
        of ``ANGLE_SCALES`` of its angle that is clear (its distance kept, at most ``free_m`` on
        the normal)."""
        out = np.array(points_map_m, dtype=np.float64)
        if self.room is None:
            for i in np.flatnonzero(self.blocked(out)):
                v = out[i, :2] - self.door.centre_map_m[:2]
                distance = np.array([np.linalg.norm(v)])
                angle = np.array([np.arctan2(v @ self.right_map[:2], v @ self.side_normal_map[:2])])
                height = np.array([out[i, 2] - self.floor_z_m])
                scale = self.angle_scale(distance, angle, height)
                if scale == 0.0:
                    distance = np.minimum(distance, self.free_m)
                out[i] = self.position(distance, scale * angle, height)[0]
            return out
        lo = self.room.min_map_m + WALL_MARGIN_M
        hi = self.room.max_map_m - WALL_MARGIN_M
        out[:, :2] = np.clip(out[:, :2], lo[:2], hi[:2])
        return out

    def blocked(self, points_map_m: np.ndarray) -> np.ndarray:
        """True for the N×3 positions (m, map) an outdoor camera may not take (in
        ``keep_out_map``); all False in a room."""
        p = np.asarray(points_map_m, np.float64).reshape(-1, 3)
        if self.keep_out_map is None:
            return np.zeros(p.shape[0], bool)
        return np.asarray(shapely.contains_xy(self.keep_out_map, p[:, 0], p[:, 1]), bool)

    def angle_scale(self, distance_m, angle_rad, height_m) -> float:
        """The first of ``ANGLE_SCALES`` that, applied to the angles of a whole path of
        :meth:`position` arguments, leaves every position clear of ``keep_out_map`` (one scale for
        all, so a path stays smooth); 0 where none does: on the normal, which is outside every
        footprint for ``free_m`` (m)."""
        a = np.asarray(angle_rad, float)
        for scale in ANGLE_SCALES:
            if not np.any(self.blocked(self.position(distance_m, scale * a, height_m))):
                return scale
        return 0.0


def door_views(world: SimWorld) -> list[DoorView]:
    """Every (door, side) with at least 3.5 m of free space in front, best first.

    A side with a room (a room's box half a metre in front of the door) is free as far as the
    model's triangles allow. A side without one is outdoors and is used only for an exterior
    door's outward side: opposite the door's room, or the side its normal points to when it has
    none (a building without LOD4 rooms: its other side is the empty building), and only where
    ``OUTSIDE_PROBE_M`` in front of it is outside every footprint; it is free until the model's
    triangles or another building's footprint, less ``WALL_MARGIN_M``.
    """
    footprints, keep_out = world.footprint_union(), world.footprint_union(WALL_MARGIN_M)
    views = []
    for door in world.doors:
        n = np.asarray(door.normal_map, float).copy()
        n[2] = 0.0
        if np.linalg.norm(n) < 1e-6:
            continue
        n /= np.linalg.norm(n)
        rooms = [_room_in_front(world, door, side) for side in (n, -n)]
        for k, side in enumerate((n, -n)):
            room, other_room = rooms[k], rooms[1 - k]
            if room is None and not _is_outward(world, door, side, k == 0, other_room):
                continue
            probe = door.centre_map_m.copy()
            probe[2] = door.corners_map_m[:, 2].min() + 1.5
            free = world.ray_distance_m(probe + 0.01 * side, side, skip_ids={door.object_id})
            free = min(free, 30.0) - WALL_MARGIN_M
            if room is None:
                reach = _free_of_footprints_m(footprints, door.centre_map_m, side, 30.0)
                free = min(free, reach - WALL_MARGIN_M)
            if free >= 3.5:
                views.append(DoorView(door, side, free, room, None if room else keep_out))
    views.sort(key=lambda v: (-min(v.free_m, DOOR_DISTANCE_RANGE_M[1]), v.door.gml_id))
    if not views:
        raise SimulationError(
            "the model has no door with 3.5 m of free space in front of it; the door scenarios "
            "need at least one"
        )
    return views


def _room_in_front(world: SimWorld, door: SimDoor, side: np.ndarray) -> SimRoom | None:
    """The room whose box holds the point half a metre in front of ``door`` on ``side``."""
    inside = door.centre_map_m + 0.5 * side
    return next((r for r in world.rooms if r.contains(inside[None])[0]), None)


def _is_outward(
    world: SimWorld, door: SimDoor, side: np.ndarray, along_normal: bool, other_room: SimRoom | None
) -> bool:
    """Whether the room-less ``side`` (unit, horizontal) of ``door`` is its outward side: the one
    away from its room, else the one its normal points to (``along_normal``), and outside every
    footprint ``OUTSIDE_PROBE_M`` in front of the door."""
    if other_room is None and not along_normal:
        return False
    return not world.in_footprint((door.centre_map_m + OUTSIDE_PROBE_M * side)[None])[0]


def _free_of_footprints_m(
    footprints_map: BaseGeometry, start_map_m: np.ndarray, side: np.ndarray, reach_m: float
) -> float:
    """Distance (m) from ``start_map_m`` along the horizontal unit ``side`` to where the ray
    enters ``footprints_map`` (map xy) after leaving the part it starts in (the door's own
    building: a door sits at the back of its reveal, inside the outline); ``reach_m`` when it
    does not within that reach."""
    a = np.asarray(start_map_m, float)[:2]
    ray = shapely.LineString([a, a + reach_m * np.asarray(side, float)[:2]])
    # An intersection may hold empty parts (a ray grazing a vertex): they start nowhere.
    starts = [
        min(ray.project(shapely.Point(c)) for c in shapely.get_coordinates(part))
        for part in shapely.get_parts(ray.intersection(footprints_map))
        if not part.is_empty
    ]
    return float(min((t for t in starts if t > 1e-6), default=reach_m))


def door_approach(view: DoorView, rng: np.random.Generator) -> tuple[CameraPath, dict]:
    """Walk from ~9 m to ~3 m toward a door, looking at and around it, the angle to the door's
    normal changing from near straight to up to 70° (thesis M1-M4; outdoors less, or the other
    way round, where a building stands in the way: :meth:`DoorView.angle_scale`). Returns
    the path and what was chosen."""
    d0 = min(DOOR_DISTANCE_RANGE_M[1] + rng.uniform(-0.5, 0.0), view.free_m)
    d1 = min(DOOR_DISTANCE_RANGE_M[0] + rng.uniform(0.0, 0.3), 0.5 * d0)
    a0 = np.radians(rng.uniform(-15.0, 15.0))
    a1 = np.radians(rng.choice([-1.0, 1.0]) * rng.uniform(45.0, MAX_ANGLE_DEG))
    height = rng.uniform(*EYE_HEIGHT_RANGE_M)
    still_s = 1.0
    walk_s = float(np.clip((d0 - d1) / 0.5, 8.0, 13.0))
    t = _times(still_s + walk_s + 0.5)
    s = _smoothstep((t - still_s) / walk_s)
    bob = 0.015 * np.sin(2 * np.pi * 1.8 * np.maximum(t - still_s, 0.0)) * (s > 0) * (s < 1)
    distance, angle = d0 + (d1 - d0) * s, a0 + (a1 - a0) * s
    # Outdoors a building may stand where the drawn angles lead: the whole path turns.
    scale = view.angle_scale(distance, angle, height + bob)
    a0, a1 = scale * a0, scale * a1
    pos = view.clamp(view.position(distance, scale * angle, height + bob))
    target = view.door.centre_map_m[None, :] + np.outer(
        _wobble(rng, t, 0.5, 0.05, 0.2), view.right_map
    )
    target[:, 2] += _wobble(rng, t, 0.35, 0.05, 0.25)
    forward = target - pos
    yaw_tremor = _wobble(rng, t, np.radians(0.6), 0.5, 3.0)
    forward = Rotation.from_rotvec(np.outer(yaw_tremor, [0, 0, 1])).apply(forward)
    roll = _wobble(rng, t, np.radians(3.0), 0.05, 0.4) + _wobble(rng, t, np.radians(0.3), 1, 4)
    path = CameraPath(t, pos, look_rotation(forward, roll))
    info = {
        "door_id": view.door.gml_id,
        "distance_m": [float(d0), float(d1)],
        "angle_deg": [float(np.degrees(a0)), float(np.degrees(a1))],
        "eye_height_m": float(height),
        "room": view.room.gml_id if view.room else None,
    }
    return path, info


LOOK_AROUND_TURN_S, LOOK_AROUND_STILL_S = 4.0, 2.0


def look_around_turns(duration_s: float) -> int:
    """The even number of turns (at least 2) that fills ``duration_s`` best."""
    turns = (duration_s - 2 * LOOK_AROUND_STILL_S) / LOOK_AROUND_TURN_S
    return max(2, 2 * round(turns / 2))


def look_around(
    view: DoorView, rng: np.random.Generator, turns: int = 6
) -> tuple[CameraPath, dict]:
    """Standing ~4 m from a door: still, ``turns`` full horizontal turns (half one way, half
    back, so the end pose is the start pose: thesis 5.4.2), still again."""
    distance = min(4.0, view.free_m)
    start = view.clamp(
        view.position(np.array([distance]), np.array([0.0]), rng.uniform(*EYE_HEIGHT_RANGE_M))
    )
    turn_s, still_s = LOOK_AROUND_TURN_S, LOOK_AROUND_STILL_S
    t = _times(2 * still_s + turns * turn_s)
    yaw = np.zeros_like(t)
    for i in range(turns):
        direction = 1.0 if i < turns // 2 else -1.0
        yaw += direction * 2 * np.pi * _smoothstep((t - still_s - i * turn_s) / turn_s)
    # The hand's sway fades in and out with the turns: switched on at once it stepped the
    # attitude by ~1.6° within one IMU sample, which no phone does (and no filter follows).
    ramp_s = 0.5
    sway = _smoothstep((t - still_s) / ramp_s) * _smoothstep((t[-1] - still_s - t) / ramp_s)
    pos = np.repeat(start, t.size, axis=0)
    pos[:, :2] += np.outer(sway * _wobble(rng, t, 0.03, 0.1, 0.5), [1.0, 0.0])
    base = view.door.centre_map_m - start[0]
    base[2] = 0.0
    forward0 = base / np.linalg.norm(base)
    forward = Rotation.from_rotvec(np.outer(yaw, [0, 0, 1])).apply(forward0)
    forward[:, 2] = np.tan(np.radians(-5.0)) + sway * _wobble(rng, t, 0.05, 0.1, 0.4)
    roll = sway * _wobble(rng, t, np.radians(2.0), 0.1, 0.5)
    path = CameraPath(t, pos, look_rotation(forward, roll))
    return path, {"door_id": view.door.gml_id, "turns": turns, "turn_s": turn_s}


def rest(view: DoorView, rng: np.random.Generator, duration_s: float = 600.0):
    """A tripod 4 m from a door, perfectly still for ``duration_s`` (thesis 5.4.2). The truth is
    sampled at 10 Hz only: the pose is constant, so the sensor models' splines are exact."""
    distance = min(4.0, view.free_m)
    angle = np.radians(rng.uniform(-20, 20))
    pos = view.clamp(view.position(np.array([distance]), np.array([angle]), rng.uniform(1.2, 1.5)))
    t = np.linspace(0.0, duration_s, int(duration_s * 10) + 1)
    forward = view.door.centre_map_m - pos[0]
    rot = look_rotation(np.repeat(forward[None], t.size, axis=0), np.zeros(t.size))
    return CameraPath(t, np.repeat(pos, t.size, axis=0), rot), {"door_id": view.door.gml_id}


def outdoor_walk(world: SimWorld, rng: np.random.Generator, speed_mps: float = 1.3):
    """Walk along the longest side of the largest building, 4-6 m out, looking at the facade."""
    if world.buildings_min_map_m.shape[0] == 0:
        raise SimulationError("outdoor-walk needs a building in the model")
    size = world.buildings_max_map_m - world.buildings_min_map_m
    b = int(np.argmax(size[:, 0] * size[:, 1]))
    lo, hi = world.buildings_min_map_m[b], world.buildings_max_map_m[b]
    along_x = (hi[0] - lo[0]) >= (hi[1] - lo[1])
    offset = rng.uniform(4.0, 6.0)
    side = rng.choice([-1.0, 1.0])
    if along_x:
        a = np.array([lo[0] - 2.0, lo[1] - offset if side < 0 else hi[1] + offset])
        b_ = np.array([hi[0] + 2.0, a[1]])
        facade = np.array([0.0, 1.0 if side < 0 else -1.0])
    else:
        a = np.array([lo[0] - offset if side < 0 else hi[0] + offset, lo[1] - 2.0])
        b_ = np.array([a[0], hi[1] + 2.0])
        facade = np.array([1.0 if side < 0 else -1.0, 0.0])
    length = float(np.linalg.norm(b_ - a))
    still_s = 1.0
    walk_s = length / speed_mps
    t = _times(2 * still_s + walk_s)
    s = _smoothstep((t - still_s) / walk_s)
    xy = a[None] + s[:, None] * (b_ - a)[None]
    z = lo[2] + rng.uniform(*EYE_HEIGHT_RANGE_M) + 0.02 * np.sin(2 * np.pi * 1.9 * t) * (s > 0)
    pos = np.c_[xy, np.broadcast_to(z, t.shape)]
    direction = (b_ - a) / length
    look = facade * np.cos(np.radians(35.0)) + direction * np.sin(np.radians(35.0))
    look = look[None] + np.outer(_wobble(rng, t, 0.25, 0.05, 0.2), direction)
    forward = np.c_[look, 0.15 + _wobble(rng, t, 0.08, 0.05, 0.3)]
    roll = _wobble(rng, t, np.radians(2.0), 0.1, 0.5)
    path = CameraPath(t, pos, look_rotation(forward, roll))
    return path, {"building_index": b, "length_m": length, "offset_m": float(offset)}
