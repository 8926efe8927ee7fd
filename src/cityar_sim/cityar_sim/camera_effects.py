"""What a phone camera does to the light: exposure, motion blur, vignetting, noise, JPEG.

Applied to the renderer's distorted RGB image, in this order: motion blur along the image motion
during the exposure, vignetting (cos⁴-like falloff), exposure gain with a soft shoulder, sensor
noise (shot noise ∝ √signal plus read noise, on the raw signal), and JPEG compression. All random
draws come from the caller's seeded generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cityar_sim.errors import SimulationError


@dataclass(frozen=True)
class ExposureModel:
    """``gain`` scales the rendered radiance (1 = good light), ``exposure_s`` the shutter time,
    ``read_noise`` and ``shot_noise`` in 8-bit levels (shot noise at full scale), ``vignetting``
    the relative falloff at the image corner, ``jpeg_quality`` 0-100."""

    gain: float = 1.0
    exposure_s: float = 0.02
    read_noise: float = 1.5
    shot_noise: float = 3.0
    vignetting: float = 0.35
    jpeg_quality: int = 85


GOOD_LIGHT = ExposureModel()
# Thesis M6: overcast, blinds shut, lights off — the phone lengthens the exposure and raises the
# ISO, so the image is darker, noisier and more blurred.
POOR_LIGHT = ExposureModel(gain=0.45, exposure_s=0.05, read_noise=4.0, shot_noise=6.0)


def _tone_curve(levels_per_unit: float = 4.0, top: float = 1024.0) -> np.ndarray:
    x = np.arange(int(top * levels_per_unit), dtype=np.float32) / levels_per_unit
    return (255.0 * (1.0 - np.exp(-x / 255.0 * 1.6)) / (1.0 - np.exp(-1.6))).astype(np.float32)


_TONE_LUT = _tone_curve()


def blur_kernel(flow_px: np.ndarray) -> np.ndarray | None:
    """A line kernel for an image motion of ``flow_px`` (du, dv) during the exposure; None when
    it moves under half a pixel."""
    du, dv = float(flow_px[0]), float(flow_px[1])
    length = float(np.hypot(du, dv))
    if length < 0.5:
        return None
    size = int(np.ceil(length)) | 1
    k = np.zeros((size, size), np.float32)
    c = size // 2
    n = max(int(np.ceil(length * 2)), 2)
    for s in np.linspace(-0.5, 0.5, n):
        x, y = c + s * du, c + s * dv
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        for xi, yi, wgt in (
            (x0, y0, (1 - fx) * (1 - fy)),
            (x0 + 1, y0, fx * (1 - fy)),
            (x0, y0 + 1, (1 - fx) * fy),
            (x0 + 1, y0 + 1, fx * fy),
        ):
            if 0 <= xi < size and 0 <= yi < size:
                k[yi, xi] += wgt
    return k / k.sum()


def vignette_map(width: int, height: int, strength: float) -> np.ndarray:
    """Relative illumination (H, W) float32: 1 at the centre, 1 − strength at the corners."""
    u = (np.arange(width) - (width - 1) / 2) / ((width - 1) / 2)
    v = (np.arange(height) - (height - 1) / 2) / ((height - 1) / 2)
    r2 = (u[None, :] ** 2 + v[:, None] ** 2) / 2.0
    return (1.0 - strength * r2 * (2.0 - r2)).astype(np.float32)


def expose(
    rgb: np.ndarray,
    rng: np.random.Generator,
    model: ExposureModel,
    flow_px: np.ndarray | None = None,
    vignette: np.ndarray | None = None,
) -> np.ndarray:
    """The sensor image (uint8 RGB) from a rendered one (uint8 RGB, H×W×3); ``flow_px`` is the
    image motion (du, dv) during the exposure, ``vignette`` a precomputed :func:`vignette_map`."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise SimulationError("expose() takes an HxWx3 uint8 image")
    img = rgb.astype(np.float32)
    if flow_px is not None:
        k = blur_kernel(np.asarray(flow_px))
        if k is not None:
            img = cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REFLECT)
    h, w = img.shape[:2]
    if vignette is None:
        vignette = vignette_map(w, h, model.vignetting)
    img *= vignette[..., None] * model.gain
    # Soft shoulder instead of a hard clip: highlights roll off like a tone curve (a LUT over
    # quarter levels is ~5× cheaper than exp per pixel).
    levels = np.clip(img * 4.0, 0, _TONE_LUT.size - 1).astype(np.uint16)
    img = _TONE_LUT[levels]
    sigma = np.sqrt(model.read_noise**2 + (model.shot_noise**2 / 255.0) * img)
    # OpenCV's generator, seeded from the caller's: ~5× faster than numpy's for a frame.
    cv2.setRNGSeed(int(rng.integers(2**31 - 1)))
    noise = np.empty(img.shape, np.float32)
    cv2.randn(noise, 0.0, 1.0)
    img += noise * sigma
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    """JPEG bytes of an RGB uint8 image (baseline, 4:2:0, deterministic)."""
    ok, buf = cv2.imencode(
        ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
    )
    if not ok:
        raise SimulationError("JPEG encoding failed")
    return buf.tobytes()
