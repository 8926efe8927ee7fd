"""The one error type of cityar_sim; boundaries (CLI) turn it into a message."""

from __future__ import annotations

from cityar_render.errors import RenderError


class SimulationError(RenderError):
    """Simulating a recording failed (bad scenario, image size, model without doors); the message
    says what and where. A RenderError, since a simulation fails at the renderer's boundary too."""
