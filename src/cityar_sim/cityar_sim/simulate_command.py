"""``cityar simulate DB --scenario NAME --out BAG``: a phone recording with ground truth.

Writes a rosbag2 MCAP bag (or, for ``door-images``, a folder of JPEGs with ``labels.json``) and
prints one JSON line: what was written (topic counts, duration, the scenario's choices).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from cityar_render.errors import RenderError
from cityar_ros.errors import RosError
from cityar_sim.errors import SimulationError
from cityar_sim.simulate import SCENARIOS, SimulationRequest


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's arguments."""
    parser.add_argument(
        "db", help="city database (from `cityar import`): a SpatiaLite file or a postgresql:// URL"
    )
    parser.add_argument("--scenario", required=True, choices=list(SCENARIOS))
    parser.add_argument("--out", required=True, type=Path, help="bag directory to create")
    parser.add_argument("--seed", type=int, default=0, help="random seed (same seed, same bag)")
    parser.add_argument("--width", type=int, help="image width (px, 4:3 with --height)")
    parser.add_argument("--height", type=int, help="image height (px)")
    parser.add_argument("--fps", type=float, help="camera frames per second")
    parser.add_argument(
        "--light", choices=["good", "poor"], help="thesis M5 / M6 (default: drawn from the seed)"
    )
    parser.add_argument(
        "--duration",
        type=float,
        help="length of the rest scenario, or of the look-around (s, in 4 s turns)",
    )
    parser.add_argument("--count", type=int, default=20, help="door-images: images with a door")
    parser.add_argument(
        "--door-free", type=int, help="door-images: door-free images (default: count / 4)"
    )
    parser.add_argument(
        "--screen", choices=["portrait", "landscape"], default="portrait", help="phone held so"
    )
    parser.add_argument("--phone", default="nexus5", help="IMU model: nexus5, xperia_z2, pixel2xl")


def run(args: argparse.Namespace) -> int:
    """Simulate; exit 0, or 2 with a message for a user error."""
    from cityar_sim.sim_world import load_sim_world
    from cityar_sim.simulate import simulate_bag, simulate_door_images

    request = SimulationRequest(
        scenario=args.scenario,
        seed=args.seed,
        width=args.width,
        height=args.height,
        fps=args.fps,
        light=args.light,
        duration_s=args.duration,
        count=args.count,
        door_free=args.door_free,
        screen=args.screen,
        phone=args.phone,
    )
    t0 = time.perf_counter()
    try:
        if args.duration is not None and args.duration <= 0:
            raise SimulationError(f"--duration must be positive, got {args.duration}")
        if args.count <= 0:
            raise SimulationError(f"--count must be positive, got {args.count}")
        if args.door_free is not None and args.door_free < 0:
            raise SimulationError(f"--door-free must not be negative, got {args.door_free}")
        request.resolved()
        if args.out.exists():
            raise SimulationError(f"{args.out} exists; choose a new --out path or remove it")
        world = load_sim_world(args.db)
        if args.scenario == "door-images":
            labels = simulate_door_images(world, request, args.out)
            result = {
                "out": str(args.out),
                "scenario": args.scenario,
                "images": len(labels["images"]),
                "door_free": sum(1 for i in labels["images"] if i["door_free"]),
            }
        else:
            summary = simulate_bag(world, request, args.out)
            result = {
                "out": str(summary.out),
                "scenario": summary.scenario,
                "duration_s": round(summary.duration_s, 3),
                "counts": summary.counts,
                "info": summary.info,
            }
    except (RenderError, RosError) as err:
        print(f"cityar simulate: {err}", file=sys.stderr)
        return 2
    result["seconds"] = round(time.perf_counter() - t0, 2)
    print(json.dumps(result))
    return 0
