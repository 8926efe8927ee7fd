"""The simulator: a phone recording with ground truth, rendered from a city model.

:func:`simulate_bag` runs one scenario (``SCENARIOS``) over a :class:`SimWorld` and writes a
rosbag2 MCAP bag (:mod:`cityar_sim.sim_bag`); :func:`simulate_door_images` writes the
labelled still-image set. Everything random is drawn from ``np.random.default_rng(seed)`` in a
fixed order, and the timestamps start at ``START_TIME`` — so a seed gives the same bag, byte
for byte.

Per camera frame: the pose from the scenario's path → the renderer (distorted like the
calibrated camera) → motion blur from the image motion over the exposure, vignetting, exposure
and noise (good or poor light, thesis M5/M6) → JPEG. The truth per frame: the camera pose and
the visible doors' corners projected with the same camera model (``cv2.projectPoints``).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pyproj

from cityar_import.srs import transformer
from cityar_render.renderer import Frame, Lighting, Renderer
from cityar_ros import topics
from cityar_ros.camera_model import CameraModel
from cityar_ros.phone_frames import t_cam_from_imu
from cityar_ros.rigid_transform import invert_rigid
from cityar_sim import camera_effects as fx
from cityar_sim import phone_sensors as ps
from cityar_sim import sim_trajectories as traj
from cityar_sim.errors import SimulationError
from cityar_sim.phone_camera import nexus5_camera
from cityar_sim.scene_dressing import MAX_VIEW_ANGLE_DEG, DressedScene, dress_world
from cityar_sim.sim_bag import NS_PER_S, BagBuilder
from cityar_sim.sim_world import SimDoor, SimWorld

# Fixed start of every recording (UTC): a late-morning in summer for sun and magnetic field.
START_TIME = dt.datetime(2026, 6, 15, 9, 30, tzinfo=dt.UTC)
START_NS = int(START_TIME.timestamp()) * NS_PER_S
# Sensor rates of the phone (Android SENSOR_DELAY_FASTEST-like IMU, a typical magnetometer).
IMU_RATE_HZ = 200.0
MAG_RATE_HZ = 50.0


@dataclass(frozen=True)
class ScenarioDefaults:
    """Default image size (px), camera rate (Hz) and whether it may happen indoors (the door
    scenarios are indoors when the chosen door side is a room)."""

    width: int
    height: int
    fps: float
    indoor: bool = True


SCENARIOS: dict[str, ScenarioDefaults] = {
    "door-approach": ScenarioDefaults(320, 240, 10.0),
    "look-around": ScenarioDefaults(320, 240, 10.0),
    "rest": ScenarioDefaults(320, 240, 1.0),
    "outdoor-walk": ScenarioDefaults(320, 240, 10.0, indoor=False),
    "door-images": ScenarioDefaults(480, 360, 0.0),
}


@dataclass(frozen=True)
class DoorFreeScene:
    """A kind of door-free image: distractors of ``kinds`` on the room's walls (none: bare
    walls), and what the camera aims at: ``distractor`` (one of them), ``window`` (a model
    window), ``wall`` (a random wall point), ``along`` (down the room's long axis, converging
    wall, floor and ceiling lines as in a corridor), ``facade`` (an outside wall, from outside)."""

    tag: str
    kinds: tuple[str, ...]
    aim: str


# The door-free images beyond the first ``count // 4`` cycle through these, so that a false
# positive rate is measured on the things a door detector confuses with doors.
DOOR_FREE_SCENES = (
    DoorFreeScene("posters", ("poster", "tall_poster", "framed_picture", "picture"), "distractor"),
    DoorFreeScene("boards", ("whiteboard", "framed_picture", "poster"), "distractor"),
    DoorFreeScene("furniture", ("cupboard", "shelf", "tall_poster"), "distractor"),
    DoorFreeScene("windows", ("poster", "picture", "whiteboard"), "window"),
    DoorFreeScene("bare", (), "wall"),
    DoorFreeScene("corridor", ("poster", "cupboard", "framed_picture", "whiteboard"), "along"),
    DoorFreeScene("outdoor", (), "facade"),
)


@dataclass(frozen=True)
class SimulationRequest:
    """What to simulate. ``light``: ``good`` (M5), ``poor`` (M6) or None (drawn from the seed);
    ``duration_s`` overrides the scenario's length where it has one (``rest``; ``look-around``:
    as many 4 s turns as fill it, default six: 28 s); ``count`` is the
    number of door images; ``door_free`` the number of door-free ones on top (None: a quarter
    of ``count``; beyond that quarter they come from ``DOOR_FREE_SCENES``)."""

    scenario: str
    seed: int = 0
    width: int | None = None
    height: int | None = None
    fps: float | None = None
    light: str | None = None
    duration_s: float | None = None
    count: int = 20
    door_free: int | None = None
    screen: str = "portrait"
    phone: str = "nexus5"

    def resolved(self) -> tuple[int, int, float]:
        """(width, height, fps) with the scenario's defaults filled in."""
        if self.scenario not in SCENARIOS:
            raise SimulationError(
                f"unknown scenario {self.scenario!r}; choose one of {', '.join(SCENARIOS)}"
            )
        d = SCENARIOS[self.scenario]
        fps = d.fps if self.fps is None else float(self.fps)
        width = self.width or d.width
        height = self.height or (width * 3 // 4 if self.width else d.height)
        if self.scenario != "door-images" and not 0 < fps <= 60:
            raise SimulationError(f"--fps must be in (0, 60], got {fps}")
        return width, height, fps


@dataclass
class SimulationSummary:
    """What was written: counts per topic, the duration (s) and the scenario's choices."""

    out: Path
    scenario: str
    duration_s: float
    counts: dict[str, int] = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    render_s: float = 0.0


def _geographic(world: SimWorld) -> tuple[float, float, float]:
    to_wgs = transformer(world.srid, 4326)
    if world.buildings_min_map_m.shape[0]:
        centre = 0.5 * (world.buildings_min_map_m.min(0) + world.buildings_max_map_m.max(0))
    else:
        centre = world.triangles_map_m.reshape(-1, 3).mean(axis=0)
    crs = centre + world.origin_crs_m
    lon, lat = to_wgs.transform(crs[0], crs[1])
    return float(lat), float(lon), float(crs[2])


def visible_doors(
    world: SimWorld, camera: CameraModel, t_map_from_cam: np.ndarray, frame: Frame
) -> list[tuple[SimDoor, np.ndarray]]:
    """Doors fully in the image, in front of the camera and at least half unoccluded, with
    their true corners (4×2 px, TL, TR, BR, BL as seen in the image)."""
    t_cam_from_map = invert_rigid(t_map_from_cam)
    eye = t_map_from_cam[:3, 3]
    out = []
    for door in world.doors:
        corners = door.corners_map_m
        if np.dot(door.normal_map, eye - door.centre_map_m) < 0:
            corners = corners[[1, 0, 3, 2]]
        p_cam = corners @ t_cam_from_map[:3, :3].T + t_cam_from_map[:3, 3]
        if np.any(p_cam[:, 2] < 0.3):
            continue
        uv = camera.project(p_cam)
        if (
            np.any(uv < 0)
            or np.any(uv[:, 0] > camera.width - 1)
            or np.any(uv[:, 1] > camera.height - 1)
        ):
            continue
        area = abs(cv2.contourArea(uv.astype(np.float32)))
        seen = int(np.count_nonzero(frame.ids == door.object_id + 1))
        if area >= 50 and seen >= 0.5 * area:
            out.append((door, uv))
    return out


def corners_visible(
    door: SimDoor, camera: CameraModel, t_map_from_cam: np.ndarray, frame: Frame
) -> list[bool]:
    """Per true corner (TL, TR, BR, BL as :func:`visible_doors` orders them) whether the image
    shows it: the door shows along ≥ 90 % of both sides' first quarter from the corner, on a line
    1 px inside their image (a curve where the lens distorts). At an angle a wall's reveal hides
    a door's near post and so its near corners; a handle may cover a little of a side."""
    t_cam_from_map = invert_rigid(t_map_from_cam)
    corners = door.corners_map_m
    if np.dot(door.normal_map, t_map_from_cam[:3, 3] - door.centre_map_m) < 0:
        corners = corners[[1, 0, 3, 2]]
    h, w = frame.ids.shape
    centre = camera.project(door.centre_map_m @ t_cam_from_map[:3, :3].T + t_cam_from_map[:3, 3])
    t = np.linspace(0.02, 0.25, 12)[:, None]
    shown = []
    for k in range(4):
        # The quarters of side k-1 (from corner k-1 to k) and side k next to corner k.
        quarters = []
        for other in (corners[k - 1], corners[(k + 1) % 4]):
            side = corners[k] + t * (other - corners[k])
            uv = camera.project(side @ t_cam_from_map[:3, :3].T + t_cam_from_map[:3, 3])
            along = np.gradient(uv, axis=0)
            inward = np.stack([-along[:, 1], along[:, 0]], axis=1)
            inward /= np.maximum(np.linalg.norm(inward, axis=1, keepdims=True), 1e-9)
            inward *= np.sign(np.sum((centre - uv) * inward, axis=1, keepdims=True))
            p = np.clip(np.rint(uv + inward).astype(int), 0, [w - 1, h - 1])
            quarters.append(np.mean(frame.ids[p[:, 1], p[:, 0]] == door.object_id + 1) >= 0.9)
        shown.append(bool(all(quarters)))
    return shown


def visible_outline(door: SimDoor, frame: Frame) -> list[list[float]]:
    """The convex hull (px, distorted image, pixel centres) of what the image shows of a door:
    where a reveal hides its near post, the quadrilateral a detector can find."""
    pixels = cv2.findNonZero((frame.ids == door.object_id + 1).astype(np.uint8))
    if pixels is None:
        return []
    return np.round(cv2.convexHull(pixels).reshape(-1, 2).astype(float), 1).tolist()


def _lighting(rng: np.random.Generator, indoor: bool, poor: bool, world: SimWorld) -> Lighting:
    if indoor:
        tilt = rng.uniform(0.0, 0.6, 2) * rng.choice([-1, 1], 2)
        to_light = np.array([tilt[0], tilt[1], 1.0])
        ambient = rng.uniform(0.5, 0.62) * (0.8 if poor else 1.0)
        return Lighting(tuple(to_light / np.linalg.norm(to_light)), ambient, 1.0 - ambient)
    from cityar_render.sun_light import sun_light

    lat, lon, _ = _geographic(world)
    sun = sun_light(lat, lon, START_NS, world.srid)
    return Lighting(tuple(sun.direction_map), sun.ambient, sun.diffuse)


class PhoneCamera:
    """The rendering and sensor chain of one recording: a renderer with the dressed scene on
    the GPU, the exposure model applied per frame (see the module docstring)."""

    def __init__(self, world: SimWorld, dressed: DressedScene, camera: CameraModel) -> None:
        self.world = world
        self.camera = camera
        self.renderer = Renderer(camera)
        self.scene = self.renderer.upload(dressed.batches)
        self.vignette: dict[float, np.ndarray] = {}

    def shoot(
        self,
        t_map_from_cam: np.ndarray,
        t_map_from_cam_next: np.ndarray | None,
        lighting: Lighting,
        exposure: fx.ExposureModel,
        rng: np.random.Generator,
        background: tuple[float, float, float, float],
    ) -> tuple[bytes, Frame, np.ndarray]:
        """JPEG, the clean rendering and its sensor image, for one pose; the image motion over
        the exposure comes from the pose ``exposure_s`` later (``t_map_from_cam_next``)."""
        frame = self.renderer.render(
            self.scene, invert_rigid(t_map_from_cam), lighting, background_rgba=background
        )
        flow = None
        if t_map_from_cam_next is not None:
            flow = self._flow(frame, t_map_from_cam, t_map_from_cam_next)
        if exposure.vignetting not in self.vignette:
            self.vignette[exposure.vignetting] = fx.vignette_map(
                self.camera.width, self.camera.height, exposure.vignetting
            )
        img = fx.expose(
            np.ascontiguousarray(frame.colour_rgba[..., :3]),
            rng,
            exposure,
            flow_px=flow,
            vignette=self.vignette[exposure.vignetting],
        )
        return fx.encode_jpeg(img, exposure.jpeg_quality), frame, img

    def _flow(self, frame: Frame, t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
        h, w = frame.depth_m.shape
        centre = frame.depth_m[h // 3 : 2 * h // 3, w // 3 : 2 * w // 3]
        finite = centre[np.isfinite(centre)]
        depth = float(np.median(finite)) if finite.size else 20.0
        ray = np.linalg.inv(self.camera.k) @ np.array([(w - 1) / 2, (h - 1) / 2, 1.0])
        p_map = t0[:3, :3] @ (ray * depth) + t0[:3, 3]
        p1 = invert_rigid(t1)
        p_cam1 = p1[:3, :3] @ p_map + p1[:3, 3]
        if p_cam1[2] <= 0.05:
            return np.zeros(2)
        uv1 = self.camera.k @ (p_cam1 / p_cam1[2])
        return uv1[:2] - np.array([(w - 1) / 2, (h - 1) / 2])

    def release(self) -> None:
        self.scene.release()
        self.renderer.release()


def _pick_view(world: SimWorld, rng: np.random.Generator) -> traj.DoorView:
    # Indoors first (the thesis's door set was shot in rooms), then any side with room to walk.
    views = traj.door_views(world)
    indoor = [v for v in views if v.room is not None and v.free_m >= 6.0]
    long = [v for v in views if v.free_m >= 6.0]
    pool = indoor or long or views
    return pool[int(rng.integers(len(pool)))]


def _path(world: SimWorld, request: SimulationRequest, rng: np.random.Generator):
    if request.scenario == "outdoor-walk":
        return traj.outdoor_walk(world, rng), None
    view = _pick_view(world, rng)
    if request.scenario == "door-approach":
        path, info = traj.door_approach(view, rng)
    elif request.scenario == "look-around":
        turns = 6 if request.duration_s is None else traj.look_around_turns(request.duration_s)
        path, info = traj.look_around(view, rng, turns)
    else:
        path, info = traj.rest(view, rng, request.duration_s or 600.0)
    return (path, info), view


def simulate_bag(world: SimWorld, request: SimulationRequest, out: Path) -> SimulationSummary:
    """Simulate ``request.scenario`` (not door-images) over ``world`` into the bag ``out``.

    A frame's stamp is the start of its exposure; its truth pose is the pose at that instant.
    """
    width, height, fps = request.resolved()
    if request.scenario == "door-images":
        raise SimulationError("door-images writes a folder of images: use simulate_door_images")
    if request.phone not in ps.PHONES:
        raise SimulationError(
            f"unknown phone {request.phone!r}; choose one of {', '.join(ps.PHONES)}"
        )
    phone = ps.PHONES[request.phone]
    camera = nexus5_camera(width, height)
    if Path(out).exists():
        raise SimulationError(f"{out} exists; choose a new --out path or remove it")
    rng = np.random.default_rng(request.seed)
    (path, info), view = _path(world, request, rng)
    # Lit and backed like a room only when the camera stands in one (an exterior door's free
    # side is outdoors: sky and sun).
    indoor = SCENARIOS[request.scenario].indoor and view is not None and view.room is not None
    poor = (rng.random() < 0.5) if request.light is None else request.light == "poor"
    info["light"] = "poor" if poor else "good"
    region = (view.room.min_map_m, view.room.max_map_m) if view and view.room else None
    facing = path.position_map_m.mean(axis=0)
    dressed = dress_world(world, rng, facing_map_m=facing, region=region, distractors=8)
    lighting = _lighting(rng, indoor, poor, world)
    exposure = fx.POOR_LIGHT if poor else fx.GOOD_LIGHT
    background = (0.62, 0.72, 0.85, 1.0) if not indoor else (0.1, 0.1, 0.1, 1.0)
    mounting = t_cam_from_imu(request.screen)

    bag = BagBuilder()
    imu_truth = path.imu_trajectory(mounting)
    imu = ps.simulate_imu(imu_truth, rng, phone, rate_hz=IMU_RATE_HZ)
    accel_var = (phone.accel_noise_density_mps2_rthz**2) * IMU_RATE_HZ
    gyro_var = (phone.gyro_noise_density_radps_rthz**2) * IMU_RATE_HZ
    for i, stamp in enumerate(imu.stamp_ns):
        bag.add_imu(
            START_NS + int(stamp), imu.accel_mps2[i], imu.gyro_radps[i], accel_var, gyro_var
        )
    imu_t_s = imu.stamp_ns / NS_PER_S
    imu_poses = path.t_map_from_cam(imu_t_s) @ invert_rigid(mounting)
    bag.add_poses(topics.TRUTH_IMU_POSE, START_NS + imu.stamp_ns, imu_poses)
    lat, lon, alt = _geographic(world)
    crs = pyproj.CRS.from_epsg(world.srid)
    field_map = ps.geomagnetic_field_map_t(lat, lon, alt, START_TIME.date(), crs)
    mag = ps.simulate_magnetometer(
        imu_truth, rng, field_map, phone, rate_hz=MAG_RATE_HZ, indoor=world.indoor
    )
    mag_var = (phone.mag_noise_ut * 1e-6) ** 2
    for stamp, f in zip(mag.stamp_ns, mag.field_t, strict=True):
        bag.add_mag(START_NS + int(stamp), f, mag_var)
    gnss = ps.simulate_gnss(
        imu_truth,
        rng,
        crs,
        world.origin_crs_m,
        indoor=world.indoor,
        vertical_srid=world.vertical_srid,
    )
    for i, stamp in enumerate(gnss.stamp_ns):
        bag.add_fix(
            START_NS + int(stamp),
            gnss.lat_deg[i],
            gnss.lon_deg[i],
            gnss.alt_m[i],
            gnss.horizontal_std_m[i],
            int(gnss.satellites[i]),
        )

    n_frames = int(np.floor((path.duration_s - exposure.exposure_s) * fps)) + 1
    frame_t = np.arange(n_frames) / fps
    frame_stamps = START_NS + np.round(frame_t * NS_PER_S).astype(np.int64)
    poses = path.t_map_from_cam(frame_t)
    poses_end = path.t_map_from_cam(frame_t + exposure.exposure_s)
    cam = PhoneCamera(world, dressed, camera)
    t_render = time.perf_counter()
    still = request.scenario == "rest"
    cached: Frame | None = None
    try:
        for i, t in enumerate(frame_t):
            stamp = int(frame_stamps[i])
            gain_drift = 1.0 + 0.04 * np.sin(2 * np.pi * t / 7.0 + request.seed)
            # Auto-exposure never holds the level exactly: a slow few-percent drift.
            exp_i = dataclasses.replace(exposure, gain=exposure.gain * gain_drift)
            if still and cached is not None:
                img = fx.expose(
                    np.ascontiguousarray(cached.colour_rgba[..., :3]),
                    rng,
                    exp_i,
                    vignette=cam.vignette[exp_i.vignetting],
                )
                jpeg, frame = fx.encode_jpeg(img, exp_i.jpeg_quality), cached
            else:
                jpeg, frame, _ = cam.shoot(poses[i], poses_end[i], lighting, exp_i, rng, background)
                cached = frame
            bag.add_image(stamp, jpeg)
            bag.add_camera_info(stamp, camera)
            doors = visible_doors(world, camera, poses[i], frame)
            bag.add_doors(stamp, [(d.gml_id_seen_from(poses[i][:3, 3]), uv) for d, uv in doors])
    finally:
        cam.release()
    render_s = time.perf_counter() - t_render
    bag.add_poses(topics.TRUTH_CAMERA_POSE, frame_stamps, poses)
    bag.write(out)
    counts = bag.counts()
    info.update(width=width, height=height, fps=fps, seed=request.seed, screen=request.screen)
    return SimulationSummary(out, request.scenario, path.duration_s, counts, info, render_s)


def _door_image_pose(view: traj.DoorView, distance_m: float, angle_rad: float, rng):
    pos = view.clamp(
        view.position(
            np.array([distance_m]),
            np.array([angle_rad]),
            np.array([rng.uniform(*traj.EYE_HEIGHT_RANGE_M)]),
        )
    )[0]
    target = view.door.centre_map_m + rng.uniform(-0.25, 0.25, 3) * [1, 1, 0.5]
    rot = traj.look_rotation((target - pos)[None], np.array([np.radians(rng.uniform(-4, 4))]))
    t = np.eye(4)
    t[:3, :3] = rot.as_matrix()[0]
    t[:3, 3] = pos
    return t


def simulate_door_images(world: SimWorld, request: SimulationRequest, out: Path) -> dict:
    """The labelled still-image set (thesis 5.3.1): ``request.count`` door images at 3-9 m and
    up to 70°, tagged M1-M4 by distance/angle and M5/M6 by light, plus ``request.door_free``
    door-free images (default ``count // 4``): up to ``count // 4`` of the walls around the door
    views with door-like distractors (tag ``walls``), the rest from ``DOOR_FREE_SCENES`` (tagged
    by scene), drawn from a second random stream so the door images do not depend on them.
    Writes ``out/NNN.jpg`` and ``out/labels.json``; returns the labels."""
    width, height, _ = request.resolved()
    out = Path(out)
    if out.exists():
        raise SimulationError(f"{out} exists; choose a new --out path or remove it")
    rng = np.random.default_rng(request.seed)
    views = traj.door_views(world)
    camera = nexus5_camera(width, height)
    images: list[dict] = []
    out.mkdir(parents=True)
    per_view: dict[int, tuple[traj.DoorView, PhoneCamera]] = {}
    n_free = max(request.count // 4, 1) if request.door_free is None else request.door_free
    n_walls = min(n_free, max(request.count // 4, 1))
    try:
        for i in range(request.count + n_walls):
            door_free = i >= request.count
            vi = int(rng.integers(len(views)))
            view = views[vi]
            if vi not in per_view:
                region = (view.room.min_map_m, view.room.max_map_m) if view.room else None
                facing = view.door.centre_map_m + 3.0 * view.side_normal_map
                dressed = dress_world(world, rng, facing, region, distractors=10)
                per_view[vi] = (view, PhoneCamera(world, dressed, camera))
            cam = per_view[vi][1]
            poor = bool(rng.random() < 0.5) if request.light is None else request.light == "poor"
            lighting = _lighting(rng, view.room is not None, poor, world)
            exposure = fx.POOR_LIGHT if poor else fx.GOOD_LIGHT
            far = min(traj.DOOR_DISTANCE_RANGE_M[1], view.free_m)
            background = (0.1, 0.1, 0.1, 1.0) if view.room else (0.62, 0.72, 0.85, 1.0)
            # A door image must show its door whole, a door-free one no door: redraw the pose
            # (the room's walls can clamp a position so that the door leaves the view).
            for _ in range(20):
                distance = rng.uniform(traj.DOOR_DISTANCE_RANGE_M[0], far)
                angle = np.radians(rng.uniform(-MAX_VIEW_ANGLE_DEG, MAX_VIEW_ANGLE_DEG))
                pose = _door_image_pose(view, distance, angle, rng)
                if door_free:
                    pose = _away_from_doors(world, view, pose, rng)
                jpeg, frame, _ = cam.shoot(pose, None, lighting, exposure, rng, background)
                doors = visible_doors(world, camera, pose, frame)
                wanted = any(d is view.door for d, _ in doors)
                if (not doors) if door_free else wanted:
                    break
            else:
                continue
            name = f"{i:03d}.jpg"
            (out / name).write_bytes(jpeg)
            true_distance = float(np.linalg.norm(pose[:3, 3] - view.door.centre_map_m))
            view_dir = pose[:3, 3] - view.door.centre_map_m
            true_angle = float(
                np.degrees(
                    np.arccos(
                        np.clip(
                            np.dot(view_dir[:2], view.side_normal_map[:2])
                            / np.linalg.norm(view_dir[:2]),
                            -1,
                            1,
                        )
                    )
                )
            )
            tags = (
                []
                if door_free
                else [
                    ("M1" if true_angle < 20 else "M3")
                    if true_distance < 5.5
                    else ("M2" if true_angle < 20 else "M4")
                ]
            )
            tags.append("M6" if poor else "M5")
            if door_free:
                tags.append("walls")
            images.append(
                {
                    "image": name,
                    "door_free": door_free,
                    "tags": tags,
                    "distance_m": None if door_free else round(true_distance, 3),
                    "angle_deg": None if door_free else round(true_angle, 2),
                    "doors": [
                        {
                            "door_id": d.gml_id_seen_from(pose[:3, 3]),
                            "corners": np.round(uv, 3).tolist(),
                            "corners_visible": corners_visible(d, camera, pose, frame),
                            "visible_outline": visible_outline(d, frame),
                        }
                        for d, uv in doors
                    ],
                    "t_map_from_cam": np.round(pose, 6).tolist(),
                }
            )
        images += _door_free_images(
            world, request, camera, out, request.count + n_walls, n_free - n_walls
        )
    finally:
        for _, cam in per_view.values():
            cam.release()
    labels = {
        "scenario": "door-images",
        "seed": request.seed,
        "width": width,
        "height": height,
        "camera": {
            "k": camera.k.tolist(),
            "dist": (camera.dist if camera.dist is not None else np.zeros(5)).tolist(),
        },
        "corner_order": "top-left, top-right, bottom-right, bottom-left as seen in the image",
        "images": images,
    }
    (out / "labels.json").write_text(json.dumps(labels, indent=1) + "\n")
    return labels


def _door_free_images(
    world: SimWorld,
    request: SimulationRequest,
    camera: CameraModel,
    out: Path,
    first: int,
    count: int,
) -> list[dict]:
    """``count`` door-free images cycling through ``DOOR_FREE_SCENES`` (outdoor only where the
    model has no room), written as ``out/NNN.jpg`` from number ``first`` on; their labels. An
    image shows no pixel of a door or of its frame, gap or handle."""
    if count <= 0:
        return []
    rng = np.random.default_rng([request.seed, 1])
    scenes = [sc for sc in DOOR_FREE_SCENES if world.rooms or sc.aim == "facade"]
    images: list[dict] = []
    cams: dict[str, tuple[PhoneCamera, set[int], DressedScene]] = {}
    try:
        for j in range(count):
            scene = scenes[j % len(scenes)]
            room = world.rooms[int(rng.integers(len(world.rooms)))] if world.rooms else None
            if scene.aim == "facade":
                room = None
            key = f"{scene.tag}:{room.gml_id if room else ''}"
            if key not in cams:
                region = (room.min_map_m, room.max_map_m) if room else None
                facing = 0.5 * (room.min_map_m + room.max_map_m) if room else None
                dressed = dress_world(
                    world,
                    rng,
                    facing,
                    region,
                    distractors=12 if scene.kinds else 0,
                    distractor_kinds=scene.kinds or ("poster",),
                    floor_of_wall=True,
                )
                door_parts = {d.object_id + 1 for d in world.doors} | {
                    a.object_id + 1 for a in dressed.added if a.kind in ("frame", "gap", "handle")
                }
                cams[key] = (PhoneCamera(world, dressed, camera), door_parts, dressed)
            cam, door_parts, dressed = cams[key]
            poor = bool(rng.random() < 0.5) if request.light is None else request.light == "poor"
            lighting = _lighting(rng, room is not None, poor, world)
            exposure = fx.POOR_LIGHT if poor else fx.GOOD_LIGHT
            background = (0.1, 0.1, 0.1, 1.0) if room else (0.62, 0.72, 0.85, 1.0)
            for _ in range(30):
                pose = _door_free_pose(world, room, scene, dressed, rng)
                if pose is None:
                    continue
                jpeg, frame, _ = cam.shoot(pose, None, lighting, exposure, rng, background)
                if not np.isin(frame.ids, list(door_parts)).any():
                    break
            else:
                continue
            name = f"{first + j:03d}.jpg"
            (out / name).write_bytes(jpeg)
            images.append(
                {
                    "image": name,
                    "door_free": True,
                    "tags": ["M6" if poor else "M5", scene.tag],
                    "distance_m": None,
                    "angle_deg": None,
                    "doors": [],
                    "t_map_from_cam": np.round(pose, 6).tolist(),
                }
            )
    finally:
        for cam, _, _ in cams.values():
            cam.release()
    return images


def _door_free_pose(world: SimWorld, room, scene: DoorFreeScene, dressed: DressedScene, rng):
    """A phone pose (``t_map_from_cam``) for a door-free image of ``scene``: held upright at
    1.2-1.7 m, 1.5-7 m from what it aims at and up to 70° off its normal; None where the draw
    does not fit the room."""
    eye_z = rng.uniform(1.2, 1.7)
    if scene.aim == "along":
        lo, hi = room.min_map_m, room.max_map_m
        axis = int(np.argmax((hi - lo)[:2]))
        sign = float(rng.choice([-1.0, 1.0]))
        pos = lo + rng.uniform(0.15, 0.85, 3) * (hi - lo)
        pos[axis] = (lo[axis] + 0.5) if sign > 0 else (hi[axis] - 0.5)
        pos[2] = lo[2] + eye_z
        yaw = np.radians(rng.uniform(-20, 20))
        forward = np.zeros(3)
        forward[axis] = sign * np.cos(yaw)
        forward[1 - axis] = np.sin(yaw)
        target = pos + 5.0 * forward + [0.0, 0.0, rng.uniform(-0.8, 0.4)]
    else:
        target, normal = _door_free_target(world, room, scene, dressed, rng)
        if target is None:
            return None
        distance = rng.uniform(1.5, 7.0)
        angle = np.radians(rng.uniform(-MAX_VIEW_ANGLE_DEG, MAX_VIEW_ANGLE_DEG))
        side = _unit_xy(np.cross([0.0, 0.0, 1.0], normal))
        pos = target + distance * (np.cos(angle) * _unit_xy(normal) + np.sin(angle) * side)
        walls = world.triangles_map_m[world.classes == "WallSurface"].reshape(-1, 3)
        floor_z = room.min_map_m[2] if room else float(walls[:, 2].min())
        pos[2] = floor_z + eye_z
        if room is not None and not room.contains(pos, 0.3)[0]:
            return None
        # Outdoors: not inside the building's footprint (grown by half a metre).
        if room is None and np.all(
            (pos[:2] > walls.min(0)[:2] - 0.5) & (pos[:2] < walls.max(0)[:2] + 0.5)
        ):
            return None
        target = target + rng.uniform(-0.3, 0.3, 3) * [1, 1, 1]
    rot = traj.look_rotation((target - pos)[None], np.array([np.radians(rng.uniform(-4, 4))]))
    t = np.eye(4)
    t[:3, :3] = rot.as_matrix()[0]
    t[:3, 3] = pos
    return t


def _door_free_target(world: SimWorld, room, scene: DoorFreeScene, dressed: DressedScene, rng):
    """The point (map, m) a door-free image aims at and the normal of its surface toward the
    camera's side; (None, None) where the scene has none."""
    if scene.aim == "distractor":
        flat = [a for a in dressed.added if a.corners_map_m is not None]
        if not flat:
            return None, None
        c = flat[int(rng.integers(len(flat)))].corners_map_m
        normal = np.cross(c[1] - c[0], c[3] - c[0])
        inside = 0.5 * (room.min_map_m + room.max_map_m)
        centre = c.mean(axis=0)
        return centre, normal if np.dot(normal, inside - centre) > 0 else -normal
    if scene.aim == "window":
        ids = np.unique(world.object_ids[world.classes == "Window"])
        if len(ids) == 0:
            return None, None
        tri = world.triangles_map_m[world.object_ids == ids[int(rng.integers(len(ids)))]]
        tri = tri.astype(np.float64)
        centre = tri.reshape(-1, 3).mean(axis=0)
        normal = np.cross(tri[0, 1] - tri[0, 0], tri[0, 2] - tri[0, 0])
        inside = 0.5 * (room.min_map_m + room.max_map_m)
        return centre, normal if np.dot(normal, inside - centre) > 0 else -normal
    classes = ("InteriorWallSurface",) if room is not None else ("WallSurface",)
    sel = np.isin(world.classes, classes)
    tri = world.triangles_map_m[sel].astype(np.float64)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(normal, axis=1)
    vertical = np.abs(normal[:, 2]) < 0.1 * np.maximum(2 * area, 1e-12)
    if room is not None:
        vertical &= room.contains(tri.mean(axis=1), -0.3)
    if not vertical.any():
        return None, None
    weights = np.where(vertical, area, 0.0)
    k = int(rng.choice(len(tri), p=weights / weights.sum()))
    a, b = rng.random(2)
    if a + b > 1:
        a, b = 1 - a, 1 - b
    point = tri[k, 0] + a * (tri[k, 1] - tri[k, 0]) + b * (tri[k, 2] - tri[k, 0])
    normal = normal[k]
    # Indoors the normal points into the room; outdoors away from the building's centre.
    toward = 0.5 * (room.min_map_m + room.max_map_m) - point if room else point - tri.mean((0, 1))
    return point, normal if np.dot(normal, toward) > 0 else -normal


def _unit_xy(v: np.ndarray) -> np.ndarray:
    """The horizontal part of ``v``, of unit length."""
    out = np.array([v[0], v[1], 0.0])
    return out / max(float(np.linalg.norm(out)), 1e-12)


def _away_from_doors(world: SimWorld, view: traj.DoorView, pose: np.ndarray, rng) -> np.ndarray:
    """Turn the camera away from every door (a door-free image of the walls)."""
    out = pose.copy()
    yaw = np.radians(rng.uniform(60, 150)) * rng.choice([-1, 1])
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    out[:3, :3] = rz @ pose[:3, :3]
    return out
