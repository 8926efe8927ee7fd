"""A PostgreSQL + PostGIS server of one's own, in a folder: for the tests, the benches and
``cityar db-server``.

The Debian packages (postgresql-15, postgresql-15-postgis-3; ``make setup`` installs them) give
the binaries; this makes a cluster in ``FOLDER/data`` (``initdb``), listening on loopback only
(127.0.0.1, a free port chosen once and kept in its postgresql.conf, no Unix socket), with one
database ``cityar`` holding the PostGIS extension, a role ``cityar`` and a generated password
(``FOLDER/password``, mode 0600): :attr:`LocalPostgres.url` is what ``--db`` takes. PostgreSQL
refuses to run as root, so when root starts it the cluster belongs to ``nobody``.
"""

from __future__ import annotations

import os
import pwd
import secrets
import shutil
import socket
import subprocess
from pathlib import Path

from cityar_import.errors import CityImportError

# Where Debian puts the server binaries, newest major version first.
POSTGRES_LIB = Path("/usr/lib/postgresql")
DATABASE = "cityar"
ROLE = "cityar"
# The unprivileged account a root caller's server runs as.
SERVER_USER_WHEN_ROOT = "nobody"
START_TIMEOUT_S = 60


def postgres_bin_dir() -> Path | None:
    """The newest installed PostgreSQL's bin folder that has PostGIS beside it; None if none."""
    if not POSTGRES_LIB.is_dir():
        return None
    versions = sorted(
        (p for p in POSTGRES_LIB.iterdir() if p.name.isdigit()),
        key=lambda p: int(p.name),
        reverse=True,
    )
    for version in versions:
        bin_dir = version / "bin"
        postgis = Path(f"/usr/share/postgresql/{version.name}/extension/postgis.control")
        if (bin_dir / "initdb").is_file() and postgis.is_file():
            return bin_dir
    return None


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class LocalPostgres:
    """A PostgreSQL cluster in ``folder`` (made on the first :meth:`start`).

    ``durable=False`` turns fsync and synchronous commit off: for throw-away clusters (tests,
    benches), whose data need not survive a crash of the machine.
    """

    def __init__(self, folder: str | Path, *, durable: bool = True) -> None:
        self.folder = Path(folder).resolve()
        self.data = self.folder / "data"
        self.log = self.folder / "server.log"
        self.durable = durable
        bin_dir = postgres_bin_dir()
        if bin_dir is None:
            raise CityImportError(
                "no PostgreSQL with PostGIS installed (run `make setup`: it installs the Debian "
                "packages postgresql-15 and postgresql-15-postgis-3)"
            )
        self.bin_dir = bin_dir
        self._user = pwd.getpwnam(SERVER_USER_WHEN_ROOT) if os.geteuid() == 0 else None

    # ---- the cluster's settings --------------------------------------------------------------
    @property
    def port(self) -> int:
        """The port in the cluster's postgresql.conf."""
        for line in (self.data / "postgresql.conf").read_text().splitlines():
            if line.startswith("port = "):
                return int(line.split("=", 1)[1].split("#")[0])
        raise CityImportError(f"{self.data}/postgresql.conf sets no port: not made by cityar")

    @property
    def url(self) -> str:
        """The ``postgresql://`` URL of the cluster's ``cityar`` database."""
        password = (self.folder / "password").read_text().strip()
        return f"postgresql://{ROLE}:{password}@127.0.0.1:{self.port}/{DATABASE}"

    def _run(self, *args: str, check: bool = True) -> int:
        """Run a server binary as the cluster's owner; its exit code (CityImportError with its
        output and the server's log when it fails and ``check``)."""
        done = subprocess.run(
            [str(self.bin_dir / args[0]), *args[1:]],
            capture_output=True,
            text=True,
            timeout=START_TIMEOUT_S,
            user=None if self._user is None else self._user.pw_uid,
            group=None if self._user is None else self._user.pw_gid,
            cwd=self.folder,
        )
        if done.returncode != 0 and check:
            log = self.log.read_text()[-2000:] if self.log.is_file() else ""
            raise CityImportError(
                f"{args[0]} failed ({done.returncode}): {done.stderr.strip()[-2000:]}\n{log}"
            )
        return done.returncode

    def _initdb(self, port: int) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        password = self.folder / "password"
        password.write_text(secrets.token_urlsafe(18) + "\n")
        password.chmod(0o600)
        if self._user is not None:
            self._check_reachable()
            for path in (self.folder, password):
                os.chown(path, self._user.pw_uid, self._user.pw_gid)
        self._run(
            "initdb", "-D", str(self.data), "-U", ROLE, "--pwfile", str(password),
            "--auth=scram-sha-256", "-E", "UTF8", "--locale=C",
        )  # fmt: skip
        settings = [
            f"port = {port}",
            "listen_addresses = '127.0.0.1'",
            "unix_socket_directories = ''",
            # Bulk loads write one large table at a time: fewer checkpoints mid-load.
            "max_wal_size = 4GB",
        ]
        if not self.durable:
            settings += ["fsync = off", "synchronous_commit = off", "full_page_writes = off"]
        with (self.data / "postgresql.conf").open("a") as conf:
            conf.write("\n# cityar db-server\n" + "\n".join(settings) + "\n")

    def _check_reachable(self) -> None:
        """As root the server runs as nobody, who must be able to reach the folder."""
        for parent in self.folder.parents:
            if not os.stat(parent).st_mode & 0o001:
                raise CityImportError(
                    f"{self.folder}: as root the server runs as '{SERVER_USER_WHEN_ROOT}', who "
                    f"cannot enter {parent}; choose a folder under /tmp or /var, or run as a "
                    "normal user"
                )

    # ---- start and stop ----------------------------------------------------------------------
    def running(self) -> bool:
        """Whether the cluster's server is up."""
        if not (self.data / "PG_VERSION").is_file():
            return False
        return self._run("pg_ctl", "status", "-D", str(self.data), check=False) == 0

    def start(self, port: int | None = None) -> str:
        """Start the server (making the cluster first if the folder has none, on ``port`` or a
        free one); the database URL. CityImportError with the server's log when it fails."""
        created = not (self.data / "PG_VERSION").is_file()
        if created:
            self._initdb(port or free_loopback_port())
        if not self.running():
            self._run("pg_ctl", "start", "-w", "-D", str(self.data), "-l", str(self.log))
        if created:
            self._create_database()
        return self.url

    def _create_database(self) -> None:
        import psycopg

        admin = self.url.rsplit("/", 1)[0] + "/postgres"
        with psycopg.connect(admin, autocommit=True) as conn:
            conn.execute(f"CREATE DATABASE {DATABASE}")
        with psycopg.connect(self.url, autocommit=True) as conn:
            conn.execute("CREATE EXTENSION postgis")

    def stop(self) -> None:
        """Stop the server (fast shutdown); nothing when it is not running."""
        if self.running():
            self._run("pg_ctl", "stop", "-w", "-m", "fast", "-D", str(self.data))

    def remove(self) -> None:
        """Stop the server and delete the folder."""
        self.stop()
        shutil.rmtree(self.folder, ignore_errors=True)
