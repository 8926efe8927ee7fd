"""The renderer names the OpenGL implementation it runs on (reports print it beside timings)."""

from __future__ import annotations

import numpy as np

from cityar_render.renderer import Renderer
from cityar_ros.camera_model import CameraModel


def test_gl_renderer_is_named_even_with_another_context_current() -> None:
    camera = CameraModel(
        k=np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]), width=640, height=480
    )
    first, second = Renderer(camera), Renderer(camera)
    try:
        assert first.gl_renderer and first.gl_renderer == second.gl_renderer
    finally:
        first.release()
        second.release()
