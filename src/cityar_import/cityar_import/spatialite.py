"""Opening a SpatiaLite database with Debian's sqlite3 and the mod_spatialite extension."""

from __future__ import annotations

import sqlite3
from pathlib import Path

from cityar_import.errors import CityImportError


def connect_spatialite(path: str | Path, *, read_only: bool = False) -> sqlite3.Connection:
    """Open ``path`` with mod_spatialite loaded; ``read_only`` opens it with ``mode=ro``."""
    try:
        if read_only:
            conn = sqlite3.connect(f"file:{Path(path)}?mode=ro", uri=True)
        else:
            conn = sqlite3.connect(str(path))
        conn.enable_load_extension(True)
        conn.load_extension("mod_spatialite")
        conn.enable_load_extension(False)
    except sqlite3.OperationalError as err:
        raise CityImportError(
            f"Could not open SpatiaLite database {path}: {err} "
            "(is libsqlite3-mod-spatialite installed?)"
        ) from None
    return conn
