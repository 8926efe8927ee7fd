"""ASCII terrain points (thesis 4.2.1): one ``E N H`` row per point, model CRS, metres.

Separators may be spaces, tabs, commas or semicolons; empty lines and lines starting with ``#``
are skipped; a single non-numeric first line is taken as a header. Rows are streamed in chunks so
a file of millions of points never sits in memory at once.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from cityar_import.errors import CityImportError

CHUNK_ROWS = 50_000
_SEPARATORS = re.compile(r"[,;\s]+")


def read_terrain_points(path: Path) -> Iterator[np.ndarray]:
    """Yield (K, 3) float64 arrays of E, N, H (model CRS, m)."""
    rows: list[float] = []
    try:
        f = path.open("r", encoding="utf-8", errors="strict")
    except OSError as err:
        raise CityImportError(f"Could not read terrain file {path}: {err.strerror}") from None
    with f:
        try:
            for line_no, line in enumerate(f, start=1):
                text = line.strip()
                if not text or text.startswith("#"):
                    continue
                fields = _SEPARATORS.split(text)
                try:
                    values = [float(v) for v in fields[:3]]
                except ValueError:
                    if line_no == 1:
                        continue
                    raise CityImportError(
                        f"{path}:{line_no}:1: expected 'E N H' numbers, got {text[:60]!r}"
                    ) from None
                if len(values) < 3 or not all(np.isfinite(values)):
                    raise CityImportError(
                        f"{path}:{line_no}:1: expected 3 finite numbers 'E N H', got {text[:60]!r}"
                    )
                rows.extend(values)
                if len(rows) >= 3 * CHUNK_ROWS:
                    yield np.array(rows).reshape(-1, 3)
                    rows = []
        except UnicodeDecodeError:
            raise CityImportError(f"{path}: not a text file of 'E N H' rows") from None
    if rows:
        yield np.array(rows).reshape(-1, 3)
