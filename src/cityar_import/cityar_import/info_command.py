"""``cityar info DB [--json]``: what is in a city database."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from cityar_import.database_info import database_info, database_messages
from cityar_import.errors import CityImportError
from cityar_import.postgis_import import is_postgres_url
from cityar_import.postgis_schema import public_url


def _database(text: str) -> Path | str:
    """A SpatiaLite path, or a ``postgresql://`` URL kept as text (a Path folds its ``//``)."""
    return text if is_postgres_url(text) else Path(text)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "db",
        type=_database,
        help="city database written by cityar import: a SpatiaLite file or a postgresql:// URL",
    )
    parser.add_argument("--json", action="store_true", help="print the contract JSON object only")


def run(args: argparse.Namespace) -> int:
    try:
        info = database_info(args.db)
    except CityImportError as err:
        print(f"cityar info: {err}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(info))
        return 0
    name = public_url(args.db) if isinstance(args.db, str) else args.db
    print(f"{name}: SRID {info['srid']}, origin {info['origin']}")
    print(f"bbox {info['bbox']}")
    if info["vertical_srid"]:
        print(f"heights EPSG:{info['vertical_srid']}")
    if info["themes"]:
        themes = ", ".join(repr(t) for t in info["themes"])  # type: ignore[union-attr]
        print(f"appearance themes {themes}; applied {info['appearance_theme']!r}")
    width = max(len(k) for k in info["counts"]) if info["counts"] else 8
    for cls, n in info["counts"].items():  # type: ignore[union-attr]
        print(f"  {cls:<{width}}  {n:>9}")
    print(
        f"triangles {info['triangles']}, invalid polygons {info['invalid_polygons']}, "
        f"polygon area {info['polygon_area_m2']:.1f} m², "
        f"triangulated {info['triangulated_area_m2']:.1f} m²"
    )
    for kind, n, example in database_messages(args.db):
        print(f"  note: {kind} × {n}" + (f" (e.g. {example})" if example else ""))
    return 0
