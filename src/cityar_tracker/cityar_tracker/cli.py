"""The one `cityar` entry point.

Subcommands live in the package that owns them; each module exposes ``add_arguments(parser)`` and
``run(args) -> int``. Modules are imported only for the subcommand that runs, so ``cityar --help``
stays fast and one package's heavy imports never slow another's command.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

# name -> (module, one-line help). A module that is not installed is left out of the listing.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "import": (
        "cityar_import.import_command",
        "stream CityGML or CityJSON files into a city database",
    ),
    "info": ("cityar_import.info_command", "what is in a city database"),
    "db-server": (
        "cityar_import.db_server_command",
        "start a local PostgreSQL + PostGIS server in a folder; prints its --db URL",
    ),
    "select": ("cityar_store.select_command", "the thesis's selection around a position"),
    "query": ("cityar_store.query_command", "the thesis's typical queries Q1-Q5"),
    "object": ("cityar_store.object_command", "everything the database knows of one object"),
    "simulate": ("cityar_sim.simulate_command", "simulate a phone recording with ground truth"),
    "generate-buildings": (
        "cityar_sim.generate_buildings_command",
        "write a seeded CityGML 2.0 LOD3 test model with doors and windows",
    ),
    "orient": (
        "cityar_tracker.orientation.orient_command",
        "the orientation filter, offline on a CSV",
    ),
    "detect-doors": ("cityar_tracker.absolute_pose.detect_doors_command", "find doors in images"),
    "eval": (
        "cityar_tracker.graph.eval_command",
        "run the graph on a recording and score it (errors only where it has ground truth)",
    ),
    "demo": (
        "cityar_tracker.graph.demo_command",
        "the main job on the shipped model and bag, or on any recording (--bag, --remap)",
    ),
    "launch": ("cityar_tracker.graph.launcher", "start the node graph from one YAML file"),
    "bridge": (
        "cityar_tracker.bridge.bridge_command",
        "serve the phone page and stream into the graph",
    ),
    "play": (
        "cityar_tracker.graph.bag_player",
        "publish a rosbag2 recording (MCAP or sqlite3) into the live graph, --remap to rename",
    ),
    "record": ("cityar_tracker.graph.bag_recorder", "record live topics into a rosbag2 MCAP bag"),
    "foxglove": (
        "cityar_tracker.graph.foxglove_server",
        "serve the live graph to the Foxglove app over WebSocket (ws://127.0.0.1:8765)",
    ),
    "reindex": (
        "cityar_tracker.graph.reindex_command",
        "repair a bag whose recorder was killed: index, summary, metadata.yaml",
    ),
}


def _available() -> dict[str, tuple[str, str]]:
    out = {}
    for name, (module, help_text) in SUBCOMMANDS.items():
        try:
            if importlib.util.find_spec(module) is not None:
                out[name] = (module, help_text)
        except ModuleNotFoundError:
            continue
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    available = _available()
    parser = argparse.ArgumentParser(
        prog="cityar",
        description="CityAR: model-based mobile AR tracking against CityGML city models in ROS 2.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_text) in available.items():
        sp = sub.add_parser(name, help=help_text, description=help_text)
        if name == wanted:
            mod = importlib.import_module(module)
            mod.add_arguments(sp)
            sp.set_defaults(_run=mod.run)
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 0 if args.command is None and not argv else 2
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
