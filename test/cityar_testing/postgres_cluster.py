"""A throw-away PostgreSQL + PostGIS cluster for tests and benches: initdb in a temporary folder,
a free loopback port, stopped and removed at the end (cityar_import.postgres_server does the
work; ``cityar db-server`` is the same for users)."""

from __future__ import annotations

import itertools
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

from cityar_import.postgres_server import LocalPostgres, postgres_bin_dir

NO_SERVER_REASON = (
    "PostgreSQL 15 with PostGIS is not installed (make setup installs the Debian packages "
    "postgresql-15 and postgresql-15-postgis-3)"
)


def server_available() -> bool:
    """Whether the Debian packages of PostgreSQL and PostGIS are installed."""
    return postgres_bin_dir() is not None


@dataclass
class PostgisCluster:
    """A running cluster; ``url`` is its ``cityar`` database (PostGIS enabled)."""

    url: str
    _names: Iterator[int] = field(default_factory=itertools.count)

    def new_database(self, stem: str = "test") -> str:
        """The URL of a new, empty database with PostGIS, for a test that writes."""
        import psycopg

        name = f"{stem}_{next(self._names)}"
        with psycopg.connect(self.url, autocommit=True) as conn:
            conn.execute(f"CREATE DATABASE {name}")
        url = self.url.rsplit("/", 1)[0] + f"/{name}"
        with psycopg.connect(url, autocommit=True) as conn:
            conn.execute("CREATE EXTENSION postgis")
        return url


@contextmanager
def postgis_cluster() -> Iterator[PostgisCluster]:
    """A cluster in a temporary folder under /tmp (reachable by the unprivileged account a
    root caller's server runs as), removed when the block ends."""
    server = LocalPostgres(tempfile.mkdtemp(prefix="cityar-pg-"), durable=False)
    try:
        yield PostgisCluster(server.start())
    finally:
        server.remove()
