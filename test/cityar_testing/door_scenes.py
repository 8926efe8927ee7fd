"""Synthetic, labelled door photographs for the detector and pose tests (seeded, no files).

A pinhole camera looks at a textured wall (plane y = 0, x East, z Up, metres) standing on a
textured floor; the wall holds a door (wooden, glass, metal, framed or open) and clutter
(pictures, a shelf, a radiator, a window); lighting, noise, blur and JPEG compression vary.
Images are rendered at twice the size and area-downsampled, so edges are anti-aliased, and the
true corners are the door opening's corners projected exactly (pixel-centre convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

WALL_X_M = (-4.0, 4.0)
WALL_Z_M = (0.0, 3.0)
FLOOR_Y_M = (0.0, 12.0)
TEXTURE_PX_PER_M = 200.0
DOOR_WIDTH_M = 1.0
DOOR_HEIGHT_M = 2.05
DOOR_KINDS = ("wood", "glass", "metal", "framed", "open", "painted")


@dataclass
class DoorScene:
    """One rendered image (BGR uint8) with its camera and truth: ``corners_px`` 4×2 (TL, TR, BR,
    BL) or None for a door-free image; ``corners_map_m`` 4×3 the door opening in the scene frame;
    ``t_cam_from_map`` 4×4; ``k`` 3×3."""

    image: np.ndarray
    corners_px: np.ndarray | None
    corners_map_m: np.ndarray
    t_cam_from_map: np.ndarray
    k: np.ndarray
    kind: str
    distance_m: float
    angle_deg: float
    dark: bool


def door_corners_map_m(
    centre_x_m: float = 0.0, width_m: float = DOOR_WIDTH_M, height_m: float = DOOR_HEIGHT_M
) -> np.ndarray:
    """The door opening's corners in the scene frame (TL, TR, BR, BL seen from +y, where the
    viewer's right is −x)."""
    x1, x0 = centre_x_m - width_m / 2, centre_x_m + width_m / 2
    return np.array([[x0, 0.0, height_m], [x1, 0.0, height_m], [x1, 0.0, 0.0], [x0, 0.0, 0.0]])


def camera_matrix(width: int, height: int, hfov_deg: float = 64.0) -> np.ndarray:
    fx = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
    return np.array([[fx, 0, (width - 1) / 2], [0, fx, (height - 1) / 2], [0, 0, 1.0]])


def look_at(position_m: np.ndarray, target_m: np.ndarray, roll_deg: float = 0.0) -> np.ndarray:
    """t_cam_from_map of a camera at ``position_m`` looking at ``target_m`` (z Up in map)."""
    forward = target_m - position_m
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    r_map_from_cam = np.stack([right, down, forward], axis=1)
    c, s = np.cos(np.radians(roll_deg)), np.sin(np.radians(roll_deg))
    roll = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    r_map_from_cam = r_map_from_cam @ roll
    t = np.eye(4)
    t[:3, :3] = r_map_from_cam.T
    t[:3, 3] = -r_map_from_cam.T @ position_m
    return t


def _noise_texture(rng: np.random.Generator, h: int, w: int, scale: int, amp: float) -> np.ndarray:
    small = rng.normal(0, amp, (max(2, h // scale), max(2, w // scale))).astype(np.float32)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)


def _wall_texture(
    rng: np.random.Generator, kind: str | None, dark: bool, size_m: tuple[float, float]
) -> np.ndarray:
    ppm = TEXTURE_PX_PER_M
    w = int((WALL_X_M[1] - WALL_X_M[0]) * ppm)
    h = int((WALL_Z_M[1] - WALL_Z_M[0]) * ppm)
    base = rng.uniform(150, 230, 3)
    tex = np.ones((h, w, 3), np.float32) * base
    tex += _noise_texture(rng, h, w, 40, 6)[..., None]
    tex += _noise_texture(rng, h, w, 3, 3)[..., None]

    def px(x_m: float, z_m: float) -> tuple[int, int]:
        return round((x_m - WALL_X_M[0]) * ppm), round((WALL_Z_M[1] - z_m) * ppm)

    # Skirting board along the floor.
    tex[px(0, 0.08)[1] :, :] = rng.uniform(60, 200, 3)
    # Clutter: pictures (landscape or square), a window, a radiator, a shelf.
    for _ in range(rng.integers(1, 5)):
        cx = rng.uniform(-3.5, 3.5)
        if kind is not None and abs(cx) < 1.3:
            continue
        pw, ph = rng.uniform(0.3, 1.0), rng.uniform(0.25, 0.8)
        cz = rng.uniform(1.2, 2.2)
        u0, v0 = px(cx - pw / 2, cz + ph / 2)
        u1, v1 = px(cx + pw / 2, cz - ph / 2)
        tex[v0:v1, u0:u1] = rng.uniform(20, 240, 3)
        inner = rng.uniform(20, 240, 3)
        m = int(0.04 * ppm)
        tex[v0 + m : v1 - m, u0 + m : u1 - m] = inner
        tex[v0 + m : v1 - m, u0 + m : u1 - m] += _noise_texture(
            rng, v1 - v0 - 2 * m, u1 - u0 - 2 * m, 8, 25
        )[..., None]
    if rng.random() < 0.6:
        cx = rng.choice([-2.6, 2.6]) + rng.uniform(-0.3, 0.3)
        u0, v0 = px(cx - 0.45, 0.75)
        u1, v1 = px(cx + 0.45, 0.2)
        tex[v0:v1, u0:u1] = 235
        for k in range(u0, u1, int(0.05 * ppm)):
            tex[v0:v1, k : k + 3] = 200
    if rng.random() < 0.5:
        # A shelf: wider than a door and not as tall, with books.
        cx = rng.choice([-2.8, 2.8])
        u0, v0 = px(cx - 0.6, 1.6)
        u1, v1 = px(cx + 0.6, 0.1)
        tex[v0:v1, u0:u1] = rng.uniform(40, 160, 3)
        for row in np.linspace(v0 + 10, v1 - 40, 4).astype(int):
            u = u0 + 8
            while u < u1 - 12:
                bw = int(rng.integers(6, 16))
                tex[row : row + int(rng.integers(40, 60)), u : u + bw] = rng.uniform(20, 250, 3)
                u += bw + 1
    if kind is not None:
        _draw_door(rng, tex, kind, px, size_m)
    if dark:
        tex *= rng.uniform(0.15, 0.3)
    return np.clip(tex, 0, 255).astype(np.uint8)


def _draw_door(
    rng: np.random.Generator, tex: np.ndarray, kind: str, px, size_m: tuple[float, float]
) -> None:
    half = size_m[0] / 2
    door_height_m = size_m[1]
    u0, v0 = px(-half, door_height_m)
    u1, v1 = px(half, 0.0)
    h, w = v1 - v0, u1 - u0
    frame_m = 0.07
    if kind in ("framed", "wood", "painted") or rng.random() < 0.4:
        fu0, fv0 = px(-half - frame_m, door_height_m + frame_m)
        fu1, _ = px(half + frame_m, 0.0)
        tex[fv0:v1, fu0:fu1] = rng.uniform(30, 250, 3)
    if kind == "wood":
        colour = rng.uniform([40, 70, 110], [80, 120, 170])
        leaf = np.ones((h, w, 3), np.float32) * colour
        grain = _noise_texture(rng, h, w, 2, 12)
        grain = cv2.resize(grain[:, :1], (w, h)) * 0.5 + _noise_texture(rng, h, w, 6, 8)
        leaf += grain[..., None]
    elif kind == "glass":
        behind = np.ones((h, w, 3), np.float32) * rng.uniform(60, 200, 3)
        behind += _noise_texture(rng, h, w, 30, 30)[..., None]
        leaf = behind
        m = int(0.06 * TEXTURE_PX_PER_M)
        frame = rng.uniform(20, 220, 3)
        leaf[:m], leaf[-m:], leaf[:, :m], leaf[:, -m:] = frame, frame, frame, frame
    elif kind == "metal":
        g = rng.uniform(90, 200)
        leaf = np.ones((h, w, 3), np.float32) * g
        leaf += np.linspace(-25, 25, w, dtype=np.float32)[None, :, None]
    elif kind == "open":
        leaf = np.ones((h, w, 3), np.float32) * rng.uniform(10, 60, 3)
        leaf += _noise_texture(rng, h, w, 20, 10)[..., None]
    else:
        leaf = np.ones((h, w, 3), np.float32) * rng.uniform(30, 250, 3)
        m = int(0.15 * TEXTURE_PX_PER_M)
        leaf[m : h // 2 - m // 2, m:-m] -= 12
        leaf[h // 2 + m // 2 : -m, m:-m] -= 12
    tex[v0:v1, u0:u1] = leaf
    if kind != "open":
        # A handle.
        hu, hv = px(half - 0.1, 1.05)
        tex[hv - 6 : hv + 6, hu - 30 : hu] = rng.uniform(0, 255, 3)


def _floor_texture(rng: np.random.Generator, dark: bool) -> np.ndarray:
    ppm = 60.0
    w = int((WALL_X_M[1] - WALL_X_M[0]) * ppm)
    h = int((FLOOR_Y_M[1] - FLOOR_Y_M[0]) * ppm)
    tex = np.ones((h, w, 3), np.float32) * rng.uniform(60, 180, 3)
    tex += _noise_texture(rng, h, w, 5, 15)[..., None]
    if rng.random() < 0.5:
        tile = int(0.5 * ppm)
        tex[::tile] -= 30
        tex[:, ::tile] -= 30
    if dark:
        tex *= rng.uniform(0.15, 0.3)
    return np.clip(tex, 0, 255).astype(np.uint8)


def render_scene(
    rng: np.random.Generator,
    width: int = 640,
    height: int = 480,
    kind: str | None = "wood",
    distance_m: float = 4.0,
    angle_deg: float = 0.0,
    dark: bool = False,
    door_size_m: tuple[float, float] = (DOOR_WIDTH_M, DOOR_HEIGHT_M),
    supersample: int = 2,
) -> DoorScene:
    """A door (``kind``, or None for a door-free image) seen from ``distance_m`` at
    ``angle_deg`` off its normal."""
    ss = supersample
    big_w, big_h = width * ss, height * ss
    k_big = camera_matrix(big_w, big_h)
    angle = np.radians(angle_deg)
    position = np.array(
        [distance_m * np.sin(angle), distance_m * np.cos(angle), rng.uniform(1.3, 1.7)]
    )
    target = np.array([rng.uniform(-0.2, 0.2), 0.0, rng.uniform(0.9, 1.3)])
    t_cam_from_map = look_at(position, target, roll_deg=rng.uniform(-3, 3))
    r, t = t_cam_from_map[:3, :3], t_cam_from_map[:3, 3]

    wall = _wall_texture(rng, kind, dark, door_size_m)
    floor = _floor_texture(rng, dark)
    ppm = TEXTURE_PX_PER_M
    # Texture pixel (s, t) centre → wall point (x, 0, z).
    m_wall = np.array([[1 / ppm, 0, WALL_X_M[0]], [0, 0, 0], [0, -1 / ppm, WALL_Z_M[1]], [0, 0, 1]])
    ppm_f = 60.0
    m_floor = np.array(
        [[1 / ppm_f, 0, WALL_X_M[0]], [0, 1 / ppm_f, FLOOR_Y_M[0]], [0, 0, 0], [0, 0, 1]]
    )
    rt = np.hstack([r, t[:, None]])
    ceiling = np.clip(rng.uniform(180, 250, 3) * (0.25 if dark else 1.0), 0, 255)
    out = np.empty((big_h, big_w, 3), np.uint8)
    out[:] = ceiling.astype(np.uint8)
    # Homographies also map points behind the camera: each texture keeps an alpha mask of its
    # part in front of the camera (depth is affine in texture coordinates), warped alike; the
    # wall, nearer, is drawn over the floor.
    for texture, m in ((floor, m_floor), (wall, m_wall)):
        th, tw = texture.shape[:2]
        ss_, tt_ = np.meshgrid(np.arange(tw), np.arange(th))
        depth_coeff = (rt @ m)[2]
        alpha = ((depth_coeff[0] * ss_ + depth_coeff[1] * tt_ + depth_coeff[2]) > 0.05).astype(
            np.uint8
        )
        homography = k_big @ rt @ m
        layer = cv2.warpPerspective(
            texture,
            homography,
            (big_w, big_h),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        mask = cv2.warpPerspective(
            alpha, homography, (big_w, big_h), flags=cv2.INTER_NEAREST, borderValue=0
        )
        cv2.copyTo(layer, mask, out)

    img = cv2.resize(out, (width, height), interpolation=cv2.INTER_AREA).astype(np.float32)
    # Lighting gradient, sensor noise, slight blur, JPEG.
    gradient = np.linspace(rng.uniform(0.7, 1.1), rng.uniform(0.7, 1.1), width, dtype=np.float32)
    img *= gradient[None, :, None]
    img += rng.normal(0, 6.0 if dark else 3.0, img.shape).astype(np.float32)
    img = np.clip(img, 0, 255).astype(np.uint8)
    img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.3, 0.8))
    ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert ok
    img = cv2.imdecode(jpg, cv2.IMREAD_COLOR)

    corners_map = door_corners_map_m(0.0, *door_size_m)
    k = camera_matrix(width, height)
    corners_px = None
    if kind is not None:
        cam = (r @ corners_map.T).T + t
        uv_big = (k_big @ cam.T).T
        uv_big = uv_big[:, :2] / uv_big[:, 2:]
        corners_px = (uv_big + 0.5) / ss - 0.5
    return DoorScene(
        img, corners_px, corners_map, t_cam_from_map, k, kind or "none", distance_m, angle_deg, dark
    )


def pose_errors(t_cam_from_map: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Camera position error (m) and rotation error (deg) of a pose against the true one."""
    p = np.linalg.inv(t_cam_from_map)[:3, 3] - np.linalg.inv(truth)[:3, 3]
    r = t_cam_from_map[:3, :3] @ truth[:3, :3].T
    return float(np.linalg.norm(p)), float(
        np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1)))
    )


def down_in_camera(t_cam_from_map: np.ndarray) -> np.ndarray:
    """Gravity's down (map −z) in camera_optical."""
    return t_cam_from_map[:3, :3] @ np.array([0.0, 0.0, -1.0])


def image_of_wall_rectangle(
    k: np.ndarray,
    width_m: float,
    height_m: float,
    bottom_m: float,
    eye_m: float,
    distance_m: float,
    angle_deg: float,
    pitch_deg: float = 0.0,
) -> np.ndarray:
    """Corners (TL, TR, BR, BL, px) through camera matrix ``k`` of a vertical rectangle
    ``bottom_m`` above the floor seen by a camera at ``eye_m`` looking at its centre from
    ``distance_m`` and ``angle_deg`` off its normal, pitched by ``pitch_deg`` on top of that
    (world z up; camera x right, y down)."""
    a = np.radians(angle_deg)
    centre = np.array([0.0, 0.0, bottom_m + 0.5 * height_m])
    eye = np.array([distance_m * np.sin(a), -distance_m * np.cos(a), eye_m])
    forward = centre - eye
    forward /= np.linalg.norm(forward)
    p = np.radians(pitch_deg)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    forward = np.cos(p) * forward + np.sin(p) * np.cross(right, forward)
    down = np.cross(forward, right)
    r_cam_from_world = np.stack([right, down, forward])
    corners = np.array(
        [
            [-0.5 * width_m, 0.0, bottom_m + height_m],
            [0.5 * width_m, 0.0, bottom_m + height_m],
            [0.5 * width_m, 0.0, bottom_m],
            [-0.5 * width_m, 0.0, bottom_m],
        ]
    )
    cam = (corners - eye) @ r_cam_from_world.T
    uv = cam @ k.T
    return uv[:, :2] / uv[:, 2:]
