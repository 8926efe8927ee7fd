"""The one error type of cityar_render; boundaries (CLI, nodes) turn it into a message."""

from __future__ import annotations


class RenderError(Exception):
    """Rendering, picking, overlay or logging failed; the message says what and where."""
