"""Appending to a SpatiaLite city database writes into the file itself, in one transaction: no
copy of the file, and an append that fails, or is killed mid-way, leaves the file byte-identical
(the killed one once the next opener, the read-only store too, has rolled its journal back)."""

from __future__ import annotations

import hashlib
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cityar_import.errors import CityImportError
from cityar_import.importer import import_files
from cityar_import.spatialite import connect_spatialite
from cityar_store.city_store import open_store

NRW = "LoD2_32_280_5657_1_NW.gml"
LOD4 = "lod4_building_v2.gml"


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _counts(db: Path) -> tuple[int, int, int]:
    conn = connect_spatialite(db, read_only=True)
    try:
        return tuple(
            conn.execute(f"SELECT count(*) FROM {t}").fetchone()[0]
            for t in ("objects", "geometries", "idx_geometries_geom")
        )  # type: ignore[return-value]
    finally:
        conn.close()


@pytest.fixture
def small_db(tmp_path: Path, sample_citygml: Path) -> Path:
    db = tmp_path / "city.sqlite"
    import_files([sample_citygml / LOD4], db, progress=False)
    return db


def test_append_writes_in_place_and_adds_up(
    small_db: Path, tmp_path: Path, sample_citygml: Path
) -> None:
    before = _counts(small_db)
    inode = small_db.stat().st_ino
    import_files([sample_citygml / NRW], small_db, progress=False)
    fresh = tmp_path / "fresh.sqlite"
    import_files([sample_citygml / NRW], fresh, progress=False)
    added = _counts(fresh)
    # The same file, not a replaced copy of it; the R*Tree holds every polygon's entry.
    assert small_db.stat().st_ino == inode
    assert _counts(small_db) == tuple(b + a for b, a in zip(before, added, strict=True))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["city.sqlite", "fresh.sqlite"]
    conn = connect_spatialite(small_db, read_only=True)
    try:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert conn.execute("SELECT rtreecheck('idx_geometries_geom')").fetchone()[0] == "ok"
    finally:
        conn.close()


def test_failed_append_rolls_back_what_it_wrote(
    small_db: Path, tmp_path: Path, sample_citygml: Path
) -> None:
    """The first file's rows are in when the second fails: all of it is rolled back."""
    truncated = tmp_path / "truncated.gml"
    data = (sample_citygml / NRW).read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    before = _sha(small_db)
    with pytest.raises(CityImportError, match=r"truncated\.gml"):
        import_files([sample_citygml / NRW, truncated], small_db, progress=False)
    assert _sha(small_db) == before
    assert not (tmp_path / "city.sqlite-journal").exists()


def test_killed_append_leaves_the_database_as_before(
    small_db: Path, tmp_path: Path, sample_citygml: Path
) -> None:
    """SIGKILL once the append has written into the file (its pages spilled past the cache):
    the next opener rolls the hot journal back, to the same bytes."""
    copies = [shutil.copy(sample_citygml / NRW, tmp_path / f"tile{k}.gml") for k in range(6)]
    before, size = _sha(small_db), small_db.stat().st_size
    code = (
        "import sys; from pathlib import Path; from cityar_import.importer import import_files; "
        "import_files([Path(p) for p in sys.argv[2:]], Path(sys.argv[1]), progress=False)"
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(small_db), *map(str, copies)])
    try:
        while proc.poll() is None and small_db.stat().st_size <= size:
            time.sleep(0.01)
        assert proc.poll() is None, "the append ended before it wrote into the file"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert (tmp_path / "city.sqlite-journal").exists()
    assert _sha(small_db) != before
    # The next opener, even the store (read-only), has SQLite roll the journal back.
    with open_store(str(small_db)) as store:
        assert len(store.doors()) == 2
    assert _sha(small_db) == before
    assert not (tmp_path / "city.sqlite-journal").exists()
    conn = connect_spatialite(small_db, read_only=True)
    try:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    finally:
        conn.close()
