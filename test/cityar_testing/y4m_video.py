"""Chromium's fake-camera file: frames written as a YUV4MPEG2 (.y4m) clip.

``--use-file-for-fake-video-capture=FILE.y4m`` plays the clip at its header's frame rate from the
moment a page opens the camera, looping at its end; every frame must have the header's size.
"""

from __future__ import annotations

from collections.abc import Iterable
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np


def write_y4m(path: Path, frames_bgr: Iterable[np.ndarray], fps: float) -> int:
    """Write 8-bit BGR frames (H×W×3, one size, W and H even) as 4:2:0 Y4M at ``fps`` (Hz);
    returns the number of frames written. ValueError for a frame of another size or shape."""
    rate = Fraction(fps).limit_denominator(1001)
    count = 0
    size: tuple[int, int] | None = None
    with path.open("wb") as f:
        for frame in frames_bgr:
            if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
                raise ValueError(f"frame {count}: need H×W×3 uint8 BGR, got {frame.shape}")
            height, width = frame.shape[:2]
            if size is None:
                if width % 2 or height % 2:
                    raise ValueError(f"4:2:0 needs an even width and height, got {width}×{height}")
                size = (width, height)
                header = f"YUV4MPEG2 W{width} H{height} F{rate.numerator}:{rate.denominator}"
                f.write(f"{header} Ip A1:1 C420jpeg\n".encode())
            elif (width, height) != size:
                clip = f"{size[0]}×{size[1]}"
                raise ValueError(f"frame {count} is {width}×{height}, the clip {clip}")
            f.write(b"FRAME\n")
            f.write(cv2.cvtColor(frame, cv2.COLOR_BGR2YUV_I420).tobytes())
            count += 1
    return count
