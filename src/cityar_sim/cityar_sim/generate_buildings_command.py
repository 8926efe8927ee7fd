"""``cityar generate-buildings --seed S --out FILE.gml [--replace]``: a parametric test model.

Writes the CityGML 2.0 LOD3 model :func:`cityar_sim.parametric_buildings.generate_city` draws
for the seed (one main building with doors and windows, one to three neighbours, a flat TIN
terrain; EPSG:25832) and prints one JSON line: what was written (buildings, doors, windows, the
site's origin).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from cityar_sim.errors import SimulationError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's arguments."""
    parser.add_argument(
        "--seed", type=int, required=True, help="random seed, ≥ 0 (same seed, same file)"
    )
    parser.add_argument("--out", type=Path, required=True, help="CityGML file to write")
    parser.add_argument("--replace", action="store_true", help="overwrite --out if it exists")


def run(args: argparse.Namespace) -> int:
    """Generate and write; exit 0, or 2 with a message for a user error."""
    from cityar_sim.parametric_buildings import generate_city

    out: Path = args.out
    try:
        if out.exists() and not args.replace:
            raise SimulationError(f"{out} exists; pass --replace to overwrite it")
        if out.is_dir():
            raise SimulationError(f"{out} is a directory; --out names the CityGML file to write")
        if not out.parent.is_dir():
            raise SimulationError(f"{out.parent} is no directory; create it first")
        city = generate_city(args.seed)
    except SimulationError as err:
        print(f"cityar generate-buildings: {err}", file=sys.stderr)
        return 2
    # Written beside the target and renamed, so an interrupted run never leaves half a file.
    partial = out.with_name(f".{out.name}.partial")
    try:
        partial.write_text(city.citygml, encoding="utf-8")
        os.replace(partial, out)
    except OSError as err:
        partial.unlink(missing_ok=True)
        print(f"cityar generate-buildings: cannot write {out}: {err}", file=sys.stderr)
        return 1
    summary = {
        "out": str(out),
        "seed": city.seed,
        "buildings": [
            {
                "gml_id": b.gml_id,
                "lod": b.lod,
                "storeys": b.storeys,
                "roof": b.roof,
                "doors": len(b.doors),
                "windows": len(b.windows),
                "reveal_depth_m": round(b.reveal_depth_m, 3),
            }
            for b in city.buildings
        ],
        "doors": len(city.doors),
        "windows": len(city.windows),
        "origin_model_m": [float(v) for v in city.origin_model_m],
    }
    print(json.dumps(summary))
    return 0
