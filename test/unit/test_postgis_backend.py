"""The PostGIS backend through the command line and at its boundaries: ``cityar import``,
``cityar query`` and ``cityar info`` with a ``postgresql://`` URL, a refused append leaving the
database as it was, backends chosen by URL scheme, unreachable servers and foreign databases as
StoreError, and ``cityar db-server`` starting and stopping a server of its own."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import psycopg
import pytest

from cityar_import.postgis_import import is_postgres_url
from cityar_import.postgis_schema import public_url
from cityar_import.postgres_server import free_loopback_port
from cityar_store.city_store import open_store
from cityar_store.errors import StoreError
from cityar_store.store_backend import open_database, url_scheme
from cityar_store.store_connection import StoreConnection
from cityar_testing.postgres_cluster import NO_SERVER_REASON, PostgisCluster, server_available

REPO = Path(__file__).resolve().parents[2]
CITYAR = Path(sys.executable).parent / "cityar"
LOD4 = REPO / "data" / "citygml" / "lod4_building_v2.gml"
LOD3 = REPO / "data" / "citygml" / "Building_LOD3-EPSG25832.gml"


def _cityar(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(CITYAR), *args], capture_output=True, text=True, timeout=300, check=False
    )


def _q1(db: str) -> list[list[str | None]]:
    done = _cityar("query", db, "Q1", "--json")
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)["results"]


def test_import_and_query_through_the_command_line(postgis: PostgisCluster) -> None:
    url = postgis.new_database("cli")
    done = _cityar("import", str(LOD4), "--db", url, "--no-progress")
    assert done.returncode == 0, done.stderr
    assert public_url(url) in done.stdout and url not in done.stdout  # no password printed
    buildings = _q1(url)
    assert [b[0] for b in buildings] == ["GML_7b1a5a6f-ddad-4c3d-a507-3eb9ee0a8e68"]
    # Appending the LOD3 model of the same building (its gml:ids are there already) is refused,
    # and the database keeps what it had.
    again = _cityar("import", str(LOD3), "--db", url, "--no-progress")
    assert again.returncode == 1
    assert "--replace" in again.stderr and url not in again.stderr
    assert _q1(url) == buildings
    replaced = _cityar("import", str(LOD3), "--db", url, "--no-progress", "--replace")
    assert replaced.returncode == 0, replaced.stderr
    assert _q1(url) != buildings


def test_info_on_a_postgis_url_as_on_spatialite(lod4_db: Path, postgis: PostgisCluster) -> None:
    url = postgis.new_database("info")
    assert _cityar("import", str(LOD4), "--db", url, "--no-progress").returncode == 0
    lite, pg = _cityar("info", str(lod4_db), "--json"), _cityar("info", url, "--json")
    assert lite.returncode == 0 and pg.returncode == 0, pg.stderr
    assert json.loads(pg.stdout) == json.loads(lite.stdout)
    text = _cityar("info", url)
    assert text.returncode == 0 and text.stdout.startswith(public_url(url))
    assert url not in text.stdout and "note:" in text.stdout
    empty = _cityar("info", postgis.new_database("info_empty"))
    assert empty.returncode == 1 and "not a city database" in empty.stderr


def test_backends_by_url_scheme(lod4_db: Path, postgis: PostgisCluster) -> None:
    assert url_scheme(lod4_db) is None and url_scheme(str(lod4_db)) is None
    assert url_scheme("postgresql://u@h/db") == "postgresql"
    assert is_postgres_url("postgres://u@h/db") and not is_postgres_url(str(lod4_db))
    for spelling in (str(lod4_db), f"sqlite:{lod4_db}", f"sqlite://{lod4_db}", f"file:{lod4_db}"):
        backend = open_database(spelling)
        assert isinstance(backend, StoreConnection) and backend.path == lod4_db
    with open_store(f"sqlite:{lod4_db}") as store:
        assert store.all_buildings()
    with pytest.raises(StoreError, match="unknown database scheme 'ftp'"):
        open_database("ftp://host/city")
    # A database without a city schema, and a server that is not there.
    with pytest.raises(StoreError, match="holds no city database"):
        open_store(postgis.new_database("empty"))
    nowhere = f"postgresql://cityar:secret@127.0.0.1:{free_loopback_port()}/cityar"
    with pytest.raises(StoreError, match="cityar db-server") as err:
        open_store(nowhere)
    assert "secret" not in str(err.value)


@pytest.mark.skipif(not server_available(), reason=NO_SERVER_REASON)
def test_db_server_starts_and_stops_a_server_of_its_own() -> None:
    # Under /tmp: as root the server runs as nobody, who must reach the folder.
    with tempfile.TemporaryDirectory(prefix="cityar-db-server-") as parent:
        Path(parent).chmod(0o755)
        folder = Path(parent) / "pg"
        started = _cityar("db-server", str(folder))
        try:
            assert started.returncode == 0, started.stderr
            url = started.stdout.strip()
            assert url.startswith("postgresql://cityar:") and "@127.0.0.1:" in url
            with psycopg.connect(url) as conn:
                assert conn.execute("SELECT postgis_lib_version()").fetchone()[0].startswith("3")
            # Started again: the same server, the same URL.
            assert _cityar("db-server", str(folder)).stdout.strip() == url
        finally:
            stopped = _cityar("db-server", str(folder), "--stop")
        assert stopped.returncode == 0, stopped.stderr
        with pytest.raises(psycopg.OperationalError):
            psycopg.connect(url, connect_timeout=3)
