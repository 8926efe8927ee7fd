"""Procedural surface textures for the simulator: plaster, wood, tiles, brick, doors, posters,
whiteboards.

Every texture is an RGB uint8 image drawn from the caller's seeded ``np.random.Generator`` with
numpy and OpenCV only, so a seed reproduces it exactly. Surface textures tile (they are made
periodic by blurring with wrap-around borders) and cover ``TILE_M`` metres; object textures
(door leaf, poster, cupboard front) cover the whole object (uv 0..1).
"""

from __future__ import annotations

import cv2
import numpy as np

# Metres covered by one repeat of each surface texture.
TILE_M: dict[str, float] = {
    "plaster": 2.0,
    "wood_floor": 2.4,
    "tiles": 1.2,
    "ceiling": 2.0,
    "brick": 1.0,
    "roof": 1.5,
    "grass": 3.0,
    "furniture_wood": 1.0,
    "metal": 1.0,
}


def _noise(rng: np.random.Generator, shape: tuple[int, int], sigma_px: float) -> np.ndarray:
    """Zero-mean, unit-std smooth noise that tiles (wrap-around blur)."""
    n = rng.standard_normal(shape)
    if sigma_px > 0:
        # A Gaussian blur done in the Fourier domain is circular, so the texture tiles seamlessly.
        fy = np.fft.fftfreq(shape[0])[:, None]
        fx = np.fft.rfftfreq(shape[1])[None, :]
        gain = np.exp(-2.0 * (np.pi * sigma_px) ** 2 * (fx * fx + fy * fy))
        n = np.fft.irfft2(np.fft.rfft2(n) * gain, s=shape)
    n = n.astype(np.float32)
    return (n - n.mean()) / max(float(n.std()), 1e-6)


def _to_rgb(base_rgb: np.ndarray, shade: np.ndarray) -> np.ndarray:
    img = np.asarray(base_rgb, np.float32)[None, None, :] * shade[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def paint(rng: np.random.Generator, low: float, high: float) -> np.ndarray:
    """A wall-paint colour: a grey level in [low, high] with a slight warm or cool tint."""
    tint = rng.choice([[1.0, 0.98, 0.93], [1.0, 1.0, 1.0], [0.94, 0.97, 1.0], [1.0, 0.95, 0.88]])
    return rng.uniform(low, high) * np.asarray(tint)


def plaster(rng: np.random.Generator, base_rgb, size: int = 256) -> np.ndarray:
    """Painted plaster: faint blotches and fine grain."""
    shade = 1.0 + 0.02 * _noise(rng, (size, size), 12) + 0.025 * _noise(rng, (size, size), 0.7)
    return _to_rgb(base_rgb, shade)


def ceiling(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """White ceiling with a little texture."""
    return plaster(rng, (236, 236, 232), size)


def wood_floor(rng: np.random.Generator, size: int = 256, planks: int = 8) -> np.ndarray:
    """Parquet planks along u: per-plank tone, stretched grain, dark seams."""
    base = np.array([150, 105, 65], np.float32) * rng.uniform(0.8, 1.15)
    grain = _noise(rng, (size, size * 4), 1.0)
    grain = cv2.resize(grain, (size, size), interpolation=cv2.INTER_AREA)
    shade = 1.0 + 0.08 * grain
    h = size // planks
    for i in range(planks):
        shade[i * h : (i + 1) * h] *= rng.uniform(0.82, 1.12)
        shade[i * h] *= 0.55
        x = int(rng.integers(0, size))
        shade[i * h : (i + 1) * h, x] *= 0.6
    return _to_rgb(base, shade)


def tiles(rng: np.random.Generator, size: int = 256, n: int = 4) -> np.ndarray:
    """Square floor tiles with grout."""
    base = np.array(rng.choice([[200, 200, 195], [170, 160, 150], [120, 125, 130]]), np.float32)
    shade = 1.0 + 0.04 * _noise(rng, (size, size), 3)
    step = size // n
    for i in range(n):
        for j in range(n):
            shade[i * step : (i + 1) * step, j * step : (j + 1) * step] *= rng.uniform(0.93, 1.05)
    shade[::step, :] = 0.6
    shade[:, ::step] = 0.6
    return _to_rgb(base, shade)


def brick(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Running-bond brick with mortar: 16 courses and 4 bricks per repeat."""
    img = np.empty((size, size, 3), np.float32)
    img[:] = (185, 180, 170)
    rows, cols = 16, 4
    bh, bw = size // rows, size // cols
    for r in range(rows):
        off = (bw // 2) * (r % 2)
        for c in range(-1, cols + 1):
            x0 = c * bw + off + 1
            tone = np.array([150, 70, 50], np.float32) * rng.uniform(0.75, 1.15)
            x_a, x_b = max(x0, 0), min(x0 + bw - 2, size)
            if x_b > x_a:
                img[r * bh + 1 : (r + 1) * bh - 1, x_a:x_b] = tone
    img *= (1.0 + 0.06 * _noise(rng, (size, size), 1.0))[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def roof(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Clay roof tiles: rows with a shadow line."""
    shade = 1.0 + 0.05 * _noise(rng, (size, size), 1.5)
    rows = 12
    for r in range(rows):
        y = r * size // rows
        shade[y : y + 3] *= 0.65
    return _to_rgb(np.array([160, 70, 50]) * rng.uniform(0.8, 1.1), shade)


def grass(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Grass/earth mottling."""
    shade = 1.0 + 0.12 * _noise(rng, (size, size), 4) + 0.08 * _noise(rng, (size, size), 0.6)
    return _to_rgb((90, 120, 60), shade)


def furniture_wood(rng: np.random.Generator, size: int = 128) -> np.ndarray:
    """Veneer for furniture surfaces."""
    grain = cv2.resize(_noise(rng, (size, size * 6), 1.0), (size, size))
    base = np.array(rng.choice([[170, 120, 75], [110, 75, 45], [205, 190, 160]]), np.float32)
    return _to_rgb(base, 1.0 + 0.07 * grain)


def metal(rng: np.random.Generator, size: int = 64) -> np.ndarray:
    """Brushed metal (handles, shelf brackets)."""
    streaks = cv2.resize(_noise(rng, (size, size * 8), 0.5), (size, size))
    return _to_rgb((175, 175, 180), 1.0 + 0.05 * streaks)


SURFACE_TEXTURES = {
    "plaster": lambda rng: plaster(rng, paint(rng, 205, 245)),
    "exterior_plaster": lambda rng: plaster(rng, paint(rng, 170, 235)),
    "wood_floor": wood_floor,
    "tiles": tiles,
    "ceiling": ceiling,
    "brick": brick,
    "roof": roof,
    "grass": grass,
    "furniture_wood": furniture_wood,
    "metal": metal,
}


def door_leaf(
    rng: np.random.Generator, width_m: float, height_m: float, dark: bool | None = None
) -> np.ndarray:
    """A door leaf covering the whole door polygon (u left→right, v top→bottom as seen).

    The leaf reaches the polygon's edge (the dark gap around it is geometry outside the polygon,
    see scene_dressing), so the polygon's edge is where the image shows the leaf's edge; styles:
    flush, two or four panels, glass strip; colours white, grey, wood.
    """
    px_per_m = 220.0
    w, h = max(int(width_m * px_per_m), 32), max(int(height_m * px_per_m), 64)
    style = rng.choice(["flush", "two_panel", "four_panel", "glass"])
    if dark is None:
        dark = bool(rng.random() < 0.5)
    if dark:
        base = np.array(rng.choice([[120, 80, 50], [90, 60, 40], [80, 85, 95]]), np.float32)
    else:
        base = np.array(rng.choice([[235, 235, 230], [215, 210, 200], [190, 200, 205]]), np.float32)
    grain = cv2.resize(_noise(rng, (h, w * 3), 1.0), (w, h))
    shade = 1.0 + (0.06 if dark else 0.015) * grain
    img = base[None, None, :] * shade[..., None]
    margin = int(0.12 * px_per_m)
    if style in ("two_panel", "four_panel"):
        n_rows = 2 if style == "two_panel" else 4
        n_cols = 1 if style == "two_panel" else 2
        ph = (h - (n_rows + 1) * margin) // n_rows
        pw = (w - (n_cols + 1) * margin) // n_cols
        for r in range(n_rows):
            for c in range(n_cols):
                x0 = margin + c * (pw + margin)
                y0 = margin + r * (ph + margin)
                cv2.rectangle(img, (x0, y0), (x0 + pw, y0 + ph), (base * 0.78).tolist(), 3)
                cv2.rectangle(
                    img, (x0 + 3, y0 + 3), (x0 + pw - 3, y0 + ph - 3), (base * 1.04).tolist(), 2
                )
    elif style == "glass":
        x0, x1 = int(0.35 * w), int(0.65 * w)
        cv2.rectangle(img, (x0, margin), (x1, int(0.55 * h)), (150, 175, 190), -1)
        cv2.rectangle(img, (x0, margin), (x1, int(0.55 * h)), (base * 0.7).tolist(), 3)
    return np.clip(img, 0, 255).astype(np.uint8)


def poster(rng: np.random.Generator, width_m: float, height_m: float) -> np.ndarray:
    """A poster or framed picture: colour blocks, a blurred 'photo', lines of 'text'."""
    px_per_m = 200.0
    w, h = max(int(width_m * px_per_m), 16), max(int(height_m * px_per_m), 16)
    img = np.empty((h, w, 3), np.float32)
    img[:] = rng.uniform(60, 250, 3)
    photo = rng.uniform(0, 255, (6, 6, 3)).astype(np.float32)
    photo = cv2.resize(photo, (w, int(h * 0.6)), interpolation=cv2.INTER_CUBIC)
    img[: photo.shape[0]] = photo
    for i in range(int(rng.integers(3, 8))):
        y = int(h * 0.65) + i * max(h // 25, 3)
        if y >= h - 4:
            break
        x1 = int(w * rng.uniform(0.4, 0.9))
        cv2.line(img, (int(w * 0.08), y), (x1, y), (20, 20, 20), max(h // 80, 1))
    frame = max(int(0.03 * px_per_m), 2)
    if rng.random() < 0.5:
        img[:frame], img[-frame:], img[:, :frame], img[:, -frame:] = 40, 40, 40, 40
    return np.clip(img, 0, 255).astype(np.uint8)


def cupboard_front(rng: np.random.Generator, width_m: float, height_m: float) -> np.ndarray:
    """The door-like front of a wardrobe/cupboard: one or two leaves with knobs, a plinth."""
    px_per_m = 200.0
    w, h = max(int(width_m * px_per_m), 16), max(int(height_m * px_per_m), 16)
    base = np.array(rng.choice([[225, 220, 210], [160, 115, 70], [120, 120, 125]]), np.float32)
    img = base[None, None, :] * (1.0 + 0.03 * _noise(rng, (h, w), 1.0))[..., None]
    leaves = int(rng.integers(1, 3))
    for i in range(1, leaves):
        x = i * w // leaves
        cv2.line(img, (x, 0), (x, h), (base * 0.5).tolist(), 2)
    for i in range(leaves):
        x = (i + 1) * w // leaves - 12 if i == 0 and leaves > 1 else i * w // leaves + 12
        cv2.circle(img, (x, int(h * 0.48)), 4, (60, 60, 60), -1)
    img[-int(0.08 * px_per_m) :] *= 0.6
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), (base * 0.55).tolist(), 2)
    return np.clip(img, 0, 255).astype(np.uint8)


def whiteboard(rng: np.random.Generator, width_m: float, height_m: float) -> np.ndarray:
    """A whiteboard: glossy off-white with a brighter sheen, a few marker strokes and boxes."""
    px_per_m = 200.0
    w, h = max(int(width_m * px_per_m), 16), max(int(height_m * px_per_m), 16)
    shade = 1.0 + 0.015 * _noise(rng, (h, w), 2.0)
    shade += 0.06 * cv2.resize(rng.random((2, 3)).astype(np.float32), (w, h), cv2.INTER_CUBIC)
    img = np.asarray([238, 240, 242], np.float32)[None, None, :] * shade[..., None]
    for _ in range(int(rng.integers(0, 7))):
        colour = np.array(rng.choice([[30, 30, 30], [40, 60, 170], [180, 40, 40], [40, 130, 60]]))
        x0, y0 = int(rng.uniform(0.05, 0.7) * w), int(rng.uniform(0.05, 0.85) * h)
        x1, y1 = x0 + int(rng.uniform(0.05, 0.3) * w), y0 + int(rng.uniform(0.0, 0.12) * h)
        if rng.random() < 0.4:
            cv2.rectangle(img, (x0, y0), (x1, y1), colour.tolist(), 2)
        else:
            cv2.line(img, (x0, y0), (x1, y1), colour.tolist(), 2)
    return np.clip(img, 0, 255).astype(np.uint8)


def window_view(rng: np.random.Generator) -> np.ndarray:
    """What a window shows: bright sky over a blurred outside, a cross mullion."""
    w, h = 128, 160
    img = np.empty((h, w, 3), np.float32)
    sky = np.array([235, 225, 200], np.float32) * rng.uniform(0.85, 1.0)
    img[:] = sky
    img[int(h * 0.6) :] = rng.uniform(80, 140, 3)
    img = cv2.GaussianBlur(img, (0, 0), 3)
    bar = 5
    img[:bar], img[-bar:], img[:, :bar], img[:, -bar:] = 240, 240, 240, 240
    img[h // 2 - 2 : h // 2 + 2], img[:, w // 2 - 2 : w // 2 + 2] = 240, 240
    return np.clip(img, 0, 255).astype(np.uint8)
