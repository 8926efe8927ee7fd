"""`cityar reindex BAG [--json]`: repair a bag whose recorder was killed (``bag_repair``).

Reads the MCAP file up to its last complete record, writes a valid MCAP with index and summary and
the rosbag2 ``metadata.yaml`` a clean stop writes, and keeps the damaged file beside it as
``<name>.mcap.orig``. Says what it recovered, per topic, and the time span; a complete bag is left
as it is. Needs as much free space beside the bag as the bag takes.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
from pathlib import Path

from cityar_tracker.errors import TrackerError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "bag", type=Path, help="rosbag2 directory (or its .mcap file) left by a killed recorder"
    )
    parser.add_argument("--json", action="store_true", help="one JSON line of what was recovered")


def run(args: argparse.Namespace) -> int:
    from cityar_tracker.graph.bag_repair import reindex_bag

    try:
        report = reindex_bag(args.bag)
    except (TrackerError, OSError) as err:
        print(f"cityar reindex: {err}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(report.as_json()))
        return 0
    if report.already_complete:
        print(f"cityar reindex: {report.bag} is complete (metadata.yaml, MCAP summary); unchanged")
        return 0
    dropped = report.file_bytes - report.complete_bytes
    print(
        f"cityar reindex: {report.bag}: recovered {report.message_count} messages, "
        f"{report.duration_s:.3f} s, {_clock(report.start_ns)} to {_clock(report.end_ns)}"
    )
    for name, topic in sorted(report.topics.items()):
        span = ((topic.last_ns or 0) - (topic.first_ns or 0)) / 1e9
        print(f"  {name} [{topic.msgtype}]: {topic.messages} messages over {span:.3f} s")
    if report.partial_chunk_messages:
        print(f"  {report.partial_chunk_messages} of them from a chunk written in part")
    tail = f"the last {dropped} bytes were no complete record" if dropped else "no bytes dropped"
    print(f"  {tail}; the damaged file is kept as {report.backup}")
    return 0


def _clock(ns: int | None) -> str:
    if ns is None:
        return "-"
    return dt.datetime.fromtimestamp(ns / 1e9, tz=dt.UTC).isoformat(timespec="milliseconds")
