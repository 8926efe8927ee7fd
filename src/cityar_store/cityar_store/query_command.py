"""`cityar query DB Q1…Q5 …`: the thesis's typical queries (5.2.1).

Q1: all buildings. Q2 GML_ID: one building. Q3 NAME: openings of the buildings with that name.
Q4 HEIGHT_M: polygons of the surfaces of buildings with that measured height. Q5 CITY_MODEL_NAME
X Y RADIUS_M: buildings of that city model within the radius of (X, Y) in the model CRS.
``--lod N`` (Q4, the query that returns geometry): each building (part) at its highest LOD up to N,
as ``cityar select --lod`` draws it; default its highest.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from typing import Any

from cityar_store.city_store import CityStore, open_store
from cityar_store.errors import StoreError
from cityar_store.lod_choice import add_lod_argument

# query -> (argument names, call with the store, the arguments and the LOD choice)
QUERIES: dict[str, tuple[tuple[str, ...], Callable[[CityStore, list[str], int | None], Any]]] = {
    "Q1": ((), lambda s, a, lod: s.all_buildings()),
    "Q2": (("GML_ID",), lambda s, a, lod: s.building(a[0])),
    "Q3": (("NAME",), lambda s, a, lod: s.openings_of_building(a[0])),
    "Q4": (
        ("HEIGHT_M",),
        lambda s, a, lod: s.surface_polygons_of_buildings_with_height(float(a[0]), max_lod=lod),
    ),
    "Q5": (
        ("CITY_MODEL_NAME", "X", "Y", "RADIUS_M"),
        lambda s, a, lod: s.buildings_in_radius(a[0], (float(a[1]), float(a[2])), float(a[3])),
    ),
}
# The queries that return geometry, so take an LOD choice.
GEOMETRY_QUERIES = ("Q4",)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("db", help="city database (from `cityar import`)")
    parser.add_argument("query", choices=sorted(QUERIES), help="which query")
    parser.add_argument("args", nargs="*", help="the query's arguments (see the module help)")
    add_lod_argument(parser, f"{'/'.join(GEOMETRY_QUERIES)}: each building (part)")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")


def run(args: argparse.Namespace) -> int:
    names, call = QUERIES[args.query]
    if len(args.args) != len(names):
        wanted = " ".join(names) or "no arguments"
        print(f"cityar query: {args.query} takes {wanted}", file=sys.stderr)
        return 2
    if args.lod is not None and args.query not in GEOMETRY_QUERIES:
        print(
            f"cityar query: {args.query} returns no geometry; --lod is for "
            f"{', '.join(GEOMETRY_QUERIES)}",
            file=sys.stderr,
        )
        return 2
    try:
        with open_store(args.db) as store:
            t0 = time.perf_counter()
            result = call(store, args.args, args.lod)
            ms = 1000.0 * (time.perf_counter() - t0)
    except ValueError as err:
        print(f"cityar query: bad number for {args.query}: {err}", file=sys.stderr)
        return 2
    except StoreError as err:
        print(f"cityar query: {err}", file=sys.stderr)
        return 1
    rows = [result] if isinstance(result, dict) else [list(r) for r in result]
    lod = None
    if args.query in GEOMETRY_QUERIES:
        lod = "highest" if args.lod is None else args.lod
    if args.json:
        out = {"query": args.query, "n": len(rows), "results": rows, "ms": ms}
        print(json.dumps(out if lod is None else {**out, "lod": lod}))
    else:
        for row in rows:
            print(row)
        at_lod = "" if lod is None else f" (LOD {lod})"
        print(f"{args.query}: {len(rows)} rows{at_lod} in {ms:.2f} ms", file=sys.stderr)
    return 0
