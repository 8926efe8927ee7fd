"""``cityar import FILE… --db DB [--terrain XYZ…] [--replace]``: stream CityGML or CityJSON into a
city DB."""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

from cityar_import.errors import CityImportError
from cityar_import.importer import FileSummary, ImportSummary, import_files
from cityar_import.postgis_import import import_into_postgis, is_postgres_url
from cityar_import.postgis_schema import public_url


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "files",
        nargs="*",
        type=Path,
        metavar="FILE",
        help="CityGML 1.0/2.0/3.0 files; CityJSON 1.1/2.0 (.json, .city.json) and CityJSONSeq "
        "(.jsonl, .city.jsonl) files",
    )
    parser.add_argument(
        "--db",
        required=True,
        help="city database to write: a SpatiaLite file, or a PostgreSQL + PostGIS database's "
        "postgresql://USER:PASSWORD@HOST:PORT/NAME URL (`cityar db-server` starts one)",
    )
    parser.add_argument(
        "--terrain",
        nargs="+",
        action="extend",
        type=Path,
        default=[],
        metavar="XYZ",
        help="ASCII terrain points, one 'E N H' row each (model CRS)",
    )
    parser.add_argument(
        "--replace", action="store_true", help="rebuild DB from these files instead of appending"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--theme",
        metavar="NAME",
        help="appearance theme that becomes the materials and textures (default: the first in "
        "the files; `cityar info` lists the themes)",
    )


def _print_file(fs: FileSummary) -> None:
    mb = fs.size_bytes / 1e6
    rate = mb / fs.seconds if fs.seconds > 0 else 0.0
    head = f"{fs.path}: "
    if fs.kind == "terrain":
        print(f"{head}{fs.terrain_points} terrain points in {fs.seconds:.2f} s")
    else:
        n_objects = sum(fs.classes.values())
        version = fs.version if fs.kind == "cityjson" else f"CityGML {fs.version}"
        print(
            f"{head}{version}, {fs.srs_name or 'no srsName'}: {n_objects} objects, "
            f"{fs.polygons} polygons ({fs.invalid_polygons} invalid), {fs.triangles} triangles, "
            f"{fs.terrain_triangles} TIN triangles in {fs.seconds:.2f} s "
            f"({rate:.1f} MB/s, {n_objects / max(fs.seconds, 1e-9):.0f} objects/s)"
        )
    for reason, n in fs.invalid_reasons.most_common():
        print(f"  invalid polygon: {reason} × {n}")
    for name, n in fs.skipped.most_common():
        print(f"  skipped: {name} × {n}")
    for warning, n in fs.warnings.items():
        print(f"  warning: {warning}" + (f" × {n}" if n > 1 else ""), file=sys.stderr)


def _print_summary(summary: ImportSummary) -> None:
    classes: Counter[str] = Counter()
    for fs in summary.files:
        classes.update(fs.classes)
    print(f"{summary.db}: SRID {summary.srid}, origin {summary.origin}")
    width = max((len(c) for c in classes), default=8)
    for cls, n in sorted(classes.items()):
        print(f"  {cls:<{width}}  {n:>9}")
    for warning, n in summary.warnings.items():
        print(f"  warning: {warning}" + (f" × {n}" if n > 1 else ""), file=sys.stderr)
    print(f"done in {summary.seconds:.2f} s")


def run(args: argparse.Namespace) -> int:
    theme = args.theme
    if theme is not None and is_postgres_url(args.db):
        print("cityar import: --theme is for SpatiaLite databases so far", file=sys.stderr)
        return 2
    try:
        target = import_into_postgis if is_postgres_url(args.db) else import_files
        summary = target(
            list(args.files),
            args.db if is_postgres_url(args.db) else Path(args.db),
            terrain=list(args.terrain),
            replace=args.replace,
            progress=not args.no_progress,
            on_file=_print_file,
            **({} if theme is None else {"theme": theme}),
        )
    except CityImportError as err:
        print(f"cityar import: {err}", file=sys.stderr)
        print(f"cityar import: {public_url(args.db)} left unchanged", file=sys.stderr)
        return 1
    _print_summary(summary)
    return 0
