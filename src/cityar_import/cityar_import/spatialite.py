"""Opening a SpatiaLite database with Debian's sqlite3 and the mod_spatialite extension."""

from __future__ import annotations

import sqlite3
from pathlib import Path
from urllib.parse import quote

from cityar_import.errors import CityImportError


def connect_spatialite(
    path: str | Path,
    *,
    read_only: bool = False,
    check_same_thread: bool = True,
    mmap_bytes: int | None = None,
) -> sqlite3.Connection:
    """Open ``path`` with mod_spatialite loaded.

    ``read_only`` opens it as a ``mode=ro`` URI (the absolute path, percent-quoted, so that a
    ``?`` or ``#`` in it stays part of the name); ``check_same_thread`` is sqlite3's;
    ``mmap_bytes`` sets ``PRAGMA mmap_size`` (bytes; None leaves SQLite's default).
    CityImportError when it cannot be opened; the sqlite3 error is its ``__cause__``.
    """
    try:
        if read_only:
            conn = sqlite3.connect(
                f"file:{quote(str(Path(path).resolve()))}?mode=ro",
                uri=True,
                check_same_thread=check_same_thread,
            )
        else:
            conn = sqlite3.connect(str(path), check_same_thread=check_same_thread)
        conn.enable_load_extension(True)
        conn.load_extension("mod_spatialite")
        conn.enable_load_extension(False)
        if mmap_bytes is not None:
            conn.execute(f"PRAGMA mmap_size = {int(mmap_bytes)}")
    except sqlite3.Error as err:
        raise CityImportError(
            f"Could not open SpatiaLite database {path}: {err} "
            "(is libsqlite3-mod-spatialite installed?)"
        ) from err
    return conn
