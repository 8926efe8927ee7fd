"""Texture image files read once each, ready for the renderer; missing ones counted, logged once.

A CityGML / CityJSON texture coordinate ``(s, t)`` has ``t`` up from the image's bottom row; GL
puts a texture's first row at t = 0, so the image is handed over bottom row first.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np

_LOG = logging.getLogger(__name__)

# Longer sides are scaled down to this (area-averaged): every GL implementation takes 4096, and a
# texture's mipmap level 0 beyond it is not sampled at a phone camera's resolution anyway.
MAX_SIDE_PX = 4096


class TextureImages:
    """Image path → RGB uint8 H×W×3 (bottom row first), read with OpenCV once per path.
    A path that cannot be read gives None, is counted in ``missing`` and logged once."""

    def __init__(self) -> None:
        self._images: dict[str, np.ndarray | None] = {}
        self.missing: set[str] = set()

    def rgb(self, path: str | None) -> np.ndarray | None:
        """The image at ``path`` (None: no path, the batch is drawn in its colour)."""
        if path is None:
            return None
        if path not in self._images:
            self._images[path] = self._read(path)
        return self._images[path]

    def _read(self, path: str) -> np.ndarray | None:
        bgr = cv2.imread(path, cv2.IMREAD_COLOR) if Path(path).is_file() else None
        if bgr is None:
            self.missing.add(path)
            _LOG.warning(
                "texture image %s cannot be read (missing or not an image): its polygons are "
                "drawn in their material's colour (%d such image(s) so far)",
                path,
                len(self.missing),
            )
            return None
        h, w = bgr.shape[:2]
        if max(h, w) > MAX_SIDE_PX:
            scale = MAX_SIDE_PX / max(h, w)
            size = (max(1, round(w * scale)), max(1, round(h * scale)))
            bgr = cv2.resize(bgr, size, interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)[::-1])
