"""A render node never truncates a recording: an .rrd already at the path (the previous run's,
or this node's before the launcher restarted it) is moved aside to the first free numbered name
(``live.rrd`` → ``live.1.rrd``, ``live.2.rrd``, …) before a new one is opened there."""

from __future__ import annotations

from pathlib import Path

from cityar_render.errors import RenderError


def rotated_name(path: Path, index: int) -> Path:
    """``<stem>.<index><suffix>`` beside ``path``."""
    return path.with_name(f"{path.stem}.{index}{path.suffix}")


def keep_previous_recording(path: Path) -> Path | None:
    """Move an existing, non-empty file at ``path`` to the first free rotated name; returns
    that name (None when there was nothing to keep; an empty file is left to be overwritten)."""
    if not path.is_file() or path.stat().st_size == 0:
        return None
    index = 1
    while rotated_name(path, index).exists():
        index += 1
    target = rotated_name(path, index)
    try:
        path.rename(target)
    except OSError as err:
        raise RenderError(f"cannot keep the previous recording {path} as {target}: {err}") from None
    return target
