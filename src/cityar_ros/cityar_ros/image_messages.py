"""The one decoder of camera messages: sensor_msgs/Image (raw) and CompressedImage (jpeg, png)
into a 3-channel uint8 array (H, W, 3) in the channel order the caller works in — RGB for the
overlay and rerun, BGR for OpenCV's detectors. A message that cannot be an image of the size it
claims raises :class:`RosError` (never a numpy or OpenCV exception), so a node drops the frame
and goes on. And its one JPEG encoder for what a node publishes as a CompressedImage."""

from __future__ import annotations

from typing import Any, Literal

import cv2
import numpy as np

from cityar_ros.errors import RosError

ChannelOrder = Literal["rgb", "bgr"]

# encoding -> (channels, conversion to RGB, conversion to BGR); None: already in that order.
_RAW_ENCODINGS: dict[str, tuple[int, int | None, int | None]] = {
    "rgb8": (3, None, cv2.COLOR_RGB2BGR),
    "bgr8": (3, cv2.COLOR_BGR2RGB, None),
    "rgba8": (4, cv2.COLOR_RGBA2RGB, cv2.COLOR_RGBA2BGR),
    "bgra8": (4, cv2.COLOR_BGRA2RGB, cv2.COLOR_BGRA2BGR),
    "mono8": (1, cv2.COLOR_GRAY2RGB, cv2.COLOR_GRAY2BGR),
}
RAW_ENCODINGS = tuple(sorted(_RAW_ENCODINGS))


def image_from_raw(msg: Any, order: ChannelOrder) -> np.ndarray:
    """A sensor_msgs/Image as uint8 (H, W, 3) in ``order``."""
    if msg.encoding not in _RAW_ENCODINGS:
        raise RosError(
            f"image encoding {msg.encoding!r} is not supported; use one of {list(RAW_ENCODINGS)}"
        )
    channels, to_rgb, to_bgr = _RAW_ENCODINGS[msg.encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0 or step < width * channels:
        raise RosError(
            f"image of {width}x{height} px with row step {step} B cannot hold "
            f"{msg.encoding} pixels ({channels} B each)"
        )
    if len(msg.data) < height * step:
        raise RosError(
            f"image data is {len(msg.data)} B, its size says {height} rows of {step} B "
            f"({height * step} B): truncated message"
        )
    rows = np.frombuffer(msg.data, np.uint8, count=height * step).reshape(height, step)
    image = rows[:, : width * channels].reshape(height, width, channels)
    conversion = to_rgb if order == "rgb" else to_bgr
    if conversion is None:
        return np.ascontiguousarray(image)
    return cv2.cvtColor(image, conversion)


def image_from_compressed(msg: Any, order: ChannelOrder) -> np.ndarray:
    """A sensor_msgs/CompressedImage (jpeg/png) as uint8 (H, W, 3) in ``order``."""
    if len(msg.data) == 0:
        raise RosError(f"compressed image ({msg.format!r}) is empty")
    # Decoded straight to the wanted order: no conversion pass on the way.
    flag = cv2.IMREAD_COLOR_RGB if order == "rgb" else cv2.IMREAD_COLOR
    image = cv2.imdecode(np.frombuffer(msg.data, np.uint8), flag)
    if image is None:
        raise RosError(f"compressed image ({msg.format!r}, {len(msg.data)} B) could not be decoded")
    return image


def jpeg_from_rgb(image_rgb: np.ndarray, quality: int) -> bytes:
    """An RGB uint8 (H, W, 3) frame as JPEG bytes for a CompressedImage (format ``jpeg``);
    ``quality`` 1..100. RosError for anything that is no such frame."""
    if image_rgb.dtype != np.uint8 or image_rgb.ndim != 3 or image_rgb.shape[2] != 3:
        raise RosError(f"a {image_rgb.dtype} {image_rgb.shape} array is no RGB uint8 frame")
    if not 1 <= quality <= 100:
        raise RosError(f"JPEG quality must be 1..100, got {quality}")
    ok, encoded = cv2.imencode(
        ".jpg", cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    if not ok:
        raise RosError(f"could not JPEG-encode a {image_rgb.shape} frame")
    return encoded.tobytes()
