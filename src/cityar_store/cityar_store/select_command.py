"""`cityar select DB --at X Y Z [--radius R] [--lod N] --json`: the thesis's selection (Fig 4.5)."""

from __future__ import annotations

import argparse
import json
import sys

from cityar_store.city_store import DEFAULT_RADIUS_M, open_store
from cityar_store.errors import StoreError
from cityar_store.lod_choice import add_lod_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("db", help="city database (from `cityar import`)")
    parser.add_argument(
        "--at",
        nargs=3,
        type=float,
        required=True,
        metavar=("X", "Y", "Z"),
        help="position in the model CRS (m); with --map in the local map frame",
    )
    parser.add_argument("--radius", type=float, default=DEFAULT_RADIUS_M, help="radius (m)")
    parser.add_argument("--map", action="store_true", help="--at is in the map frame")
    add_lod_argument(parser, "draw each object")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")


def run(args: argparse.Namespace) -> int:
    try:
        with open_store(args.db) as store:
            scene = store.select(
                args.at, radius_m=args.radius, in_map_frame=args.map, max_lod=args.lod
            )
            b, srid = store.bbox_model_m, store.srid
    except StoreError as err:
        print(f"cityar select: {err}", file=sys.stderr)
        return 1
    if not scene.city_model_id:
        # Outside every model is an answer, not an error; but a map-frame position given as
        # model CRS lands there too, so say where the models are (stderr: --json stays clean).
        print(
            f"cityar select: note: the position is in no city model; the models cover "
            f"x {b[0]:.1f}..{b[3]:.1f}, y {b[1]:.1f}..{b[4]:.1f} (model CRS, EPSG:{srid}); "
            "a map-frame position needs --map",
            file=sys.stderr,
        )
    summary = {
        "case": scene.case,
        "city_model": scene.city_model_id,
        "building": scene.building_id or None,
        "room": scene.room_id or None,
        "objects": len(scene.object_ids),
        "polygons": scene.polygon_count,
        "triangles": scene.triangle_count,
        "materials": len(scene.batches),
        "features": len(scene.features_in_radius),
        "lod": "highest" if scene.max_lod is None else scene.max_lod,
        "lods_drawn": None if scene.lod_range is None else list(scene.lod_range),
        "ms": round(scene.query_ms, 3),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        for key, value in summary.items():
            print(f"{key:>10}: {value}")
    return 0
