"""``cityar db-server FOLDER [--port N] [--stop]``: a PostgreSQL + PostGIS server in FOLDER, for
``cityar import --db URL`` and every ``--db`` / ``db`` parameter; prints the URL."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cityar_import.errors import CityImportError
from cityar_import.postgres_server import LocalPostgres


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "folder", type=Path, help="the cluster's folder (made on the first start, kept after)"
    )
    parser.add_argument(
        "--port",
        type=int,
        default=None,
        help="loopback port of a new cluster (default: a free one)",
    )
    parser.add_argument("--stop", action="store_true", help="stop the server instead")


def run(args: argparse.Namespace) -> int:
    try:
        server = LocalPostgres(args.folder)
        if args.stop:
            server.stop()
            print(f"{args.folder}: stopped")
            return 0
        url = server.start(args.port)
    except CityImportError as err:
        print(f"cityar db-server: {err}", file=sys.stderr)
        return 1
    print(url)
    print(
        f"(log: {server.log}; stop with `cityar db-server {args.folder} --stop`)", file=sys.stderr
    )
    return 0
