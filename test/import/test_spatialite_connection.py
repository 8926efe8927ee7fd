"""The one SpatiaLite connector: read-only URIs, the mmap size, sharing across threads."""

from __future__ import annotations

import sqlite3
import threading
from pathlib import Path

import pytest

from cityar_import.errors import CityImportError
from cityar_import.spatialite import connect_spatialite


def _database(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    db = folder / "city.sqlite"
    conn = connect_spatialite(db)
    conn.execute("CREATE TABLE t (x INTEGER)")
    conn.execute("INSERT INTO t VALUES (7)")
    conn.commit()
    conn.close()
    return db


def test_a_read_only_connection_reads_with_spatialite_and_refuses_writes(tmp_path: Path) -> None:
    conn = connect_spatialite(_database(tmp_path), read_only=True)
    assert conn.execute("SELECT x, ST_X(MakePoint(1.5, 2.0)) FROM t").fetchone() == (7, 1.5)
    with pytest.raises(sqlite3.OperationalError, match="readonly"):
        conn.execute("INSERT INTO t VALUES (8)")


def test_a_path_with_uri_characters_opens_read_only(tmp_path: Path) -> None:
    conn = connect_spatialite(_database(tmp_path / "a ?b#c%20"), read_only=True)
    assert conn.execute("SELECT x FROM t").fetchone() == (7,)


def test_mmap_size_is_set_when_asked(tmp_path: Path) -> None:
    conn = connect_spatialite(_database(tmp_path), read_only=True, mmap_bytes=2**20)
    assert conn.execute("PRAGMA mmap_size").fetchone() == (2**20,)


def test_a_connection_opened_for_any_thread_works_on_another(tmp_path: Path) -> None:
    conn = connect_spatialite(_database(tmp_path), read_only=True, check_same_thread=False)
    rows: list[tuple] = []
    worker = threading.Thread(target=lambda: rows.extend(conn.execute("SELECT x FROM t")))
    worker.start()
    worker.join()
    assert rows == [(7,)]


def test_a_missing_read_only_database_is_an_import_error_caused_by_sqlite(tmp_path: Path) -> None:
    with pytest.raises(CityImportError, match="Could not open SpatiaLite database") as caught:
        connect_spatialite(tmp_path / "absent.sqlite", read_only=True)
    assert isinstance(caught.value.__cause__, sqlite3.Error)
