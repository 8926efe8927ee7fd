"""Topic remapping for replaying a recording whose topics are named otherwise (another app's, a
driver's, an older bridge's): rules ``FROM:=TO`` from a recording's topic to the topic the player
publishes it on — for `cityar eval` and `cityar demo` one of the contract's
(``cityar_ros.topics``). ROS-free.

On the command line (`cityar play`, `cityar eval`, `cityar demo`)::

    --remap /android/imu:=/phone/imu/data_raw --remap /cam/image/compressed:=/phone/camera/image_raw/compressed
    --remap-file remap.yaml

where ``remap.yaml`` is one YAML mapping of recording topic to published topic::

    /android/imu: /phone/imu/data_raw
    /cam/image/compressed: /phone/camera/image_raw/compressed

A ``--remap`` rule overrides the file's rule for the same topic; topics without a rule keep their
names. Only topic names change: the messages (and their ``header.frame_id``) go out as recorded.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from cityar_tracker.errors import TrackerError

SEPARATOR = ":="
# A fully qualified ROS 2 topic name: "/"-separated tokens of letters, digits and "_", none
# starting with a digit (rosbag2 stores every topic fully qualified).
TOPIC_NAME = re.compile(r"(/[A-Za-z_][A-Za-z0-9_]*)+")
EXAMPLE = "/android/imu:=/phone/imu/data_raw"


def _check_name(name: str, what: str) -> str:
    if not TOPIC_NAME.fullmatch(name):
        raise TrackerError(
            f"{what} {name!r} is not a topic name (absolute, e.g. /phone/imu/data_raw: "
            "'/'-separated letters, digits and '_', no token starting with a digit)"
        )
    return name


def parse_rule(text: str) -> tuple[str, str]:
    """``FROM:=TO`` → (FROM, TO); TrackerError saying what is wrong with it."""
    if text.count(SEPARATOR) != 1:
        raise TrackerError(f"{text!r} is not FROM:=TO (e.g. {EXAMPLE})")
    source, target = (part.strip() for part in text.split(SEPARATOR))
    _check_name(source, "FROM")
    _check_name(target, "TO")
    if source == target:
        raise TrackerError(f"{text!r} maps {source} onto itself")
    return source, target


def load_rules(path: Path) -> dict[str, str]:
    """The rules of a remap YAML file (one mapping FROM: TO); TrackerError naming the file."""
    import yaml

    try:
        doc = yaml.safe_load(Path(path).read_text())
    except OSError as err:
        raise TrackerError(f"cannot read {path}: {err.strerror or err}") from None
    except yaml.YAMLError as err:
        raise TrackerError(f"{path} is not YAML: {err}") from None
    if not isinstance(doc, dict) or not doc:
        raise TrackerError(
            f"{path}: expected one mapping of recording topic to published topic, "
            f"e.g. '/android/imu: /phone/imu/data_raw'"
        )
    rules: dict[str, str] = {}
    for source, target in doc.items():
        if not isinstance(source, str) or not isinstance(target, str):
            raise TrackerError(f"{path}: {source!r}: {target!r} is not topic: topic")
        try:
            rules[source] = parse_rule(f"{source}{SEPARATOR}{target}")[1]
        except TrackerError as err:
            raise TrackerError(f"{path}: {err}") from None
    return rules


def remap_rule(text: str) -> tuple[str, str]:
    """argparse ``type`` of ``--remap``: its errors read "argument --remap: …"."""
    try:
        return parse_rule(text)
    except TrackerError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def remap_file(text: str) -> dict[str, str]:
    """argparse ``type`` of ``--remap-file``: its errors read "argument --remap-file: …"."""
    try:
        return load_rules(Path(text))
    except TrackerError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


@dataclass(frozen=True)
class TopicRemap:
    """Recording topic → published topic (``rules``); every other topic keeps its name."""

    rules: Mapping[str, str] = field(default_factory=dict)

    @staticmethod
    def combine(
        files: Iterable[Mapping[str, str]] = (), rules: Iterable[tuple[str, str]] = ()
    ) -> TopicRemap:
        """The files' rules (later files override earlier ones), then the command line's, which
        override the files'; one topic given two targets on the command line is an error."""
        out: dict[str, str] = {}
        for mapping in files:
            out.update(mapping)
        given: dict[str, str] = {}
        for source, target in rules:
            if given.get(source, target) != target:
                raise TrackerError(
                    f"--remap gives {source} two targets: {given[source]} and {target}"
                )
            given[source] = target
        out.update(given)
        return TopicRemap(out)

    def __bool__(self) -> bool:
        return bool(self.rules)

    def published(self, topic: str) -> str:
        """The name a recording's ``topic`` is published under."""
        return self.rules.get(topic, topic)

    def recorded(self, topic: str, bag_topics: Iterable[str]) -> str | None:
        """The recording's topic (among ``bag_topics``) that is published as ``topic``; None when
        none is."""
        return next((t for t in bag_topics if self.published(t) == topic), None)

    def check(self, bag_topics: Sequence[str], bag: Path | str) -> None:
        """TrackerError when a rule names a topic the recording lacks or two of its topics would
        be published under one name."""
        present = set(bag_topics)
        missing = sorted(set(self.rules) - present)
        if missing:
            raise TrackerError(
                f"--remap names {', '.join(missing)}, not in {bag} "
                f"(its topics: {', '.join(sorted(present)) or 'none'})"
            )
        by_target: dict[str, list[str]] = {}
        for topic in sorted(present):
            by_target.setdefault(self.published(topic), []).append(topic)
        for target, sources in by_target.items():
            if len(sources) > 1:
                raise TrackerError(
                    f"--remap: {' and '.join(sources)} of {bag} would both be published as {target}"
                )

    def as_arguments(self) -> list[str]:
        """The rules as command-line arguments, one token each (``--remap=FROM:=TO`` …): rcl
        takes a lone ``FROM:=TO`` outside ``--ros-args`` for its own (deprecated) remap rule
        and strips it from a node's arguments."""
        return [f"--remap={source}{SEPARATOR}{target}" for source, target in self.rules.items()]

    def describe(self) -> str:
        return ", ".join(f"{s} -> {t}" for s, t in self.rules.items())


def add_remap_arguments(parser: argparse.ArgumentParser, targets: Sequence[str] = ()) -> None:
    """``--remap FROM:=TO`` (repeatable) and ``--remap-file FILE.yaml``; ``targets``: the topics
    a TO may be (said in the help; checked by the command)."""
    onto = f"; TO is one of {', '.join(targets)}" if targets else ""
    parser.add_argument(
        "--remap",
        action="append",
        default=[],
        type=remap_rule,
        metavar="FROM:=TO",
        help=f"publish the recording's topic FROM as TO (repeatable; e.g. {EXAMPLE}){onto}; "
        "the messages, frame ids included, go out as recorded",
    )
    parser.add_argument(
        "--remap-file",
        action="append",
        default=[],
        type=remap_file,
        metavar="FILE.yaml",
        help="remap rules from a YAML file, one mapping 'FROM: TO' (a --remap for the same "
        "topic wins)",
    )


def joined_remap_arguments(argv: Sequence[str]) -> list[str]:
    """``argv`` with each ``--remap FROM:=TO`` / ``--remap-file FILE`` before ``--ros-args``
    joined into one token (see ``TopicRemap.as_arguments``), so that a launched node's own
    arguments survive rcl's argument parsing."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--ros-args":
            return out + list(argv[i:])
        if arg in ("--remap", "--remap-file") and i + 1 < len(argv):
            out.append(f"{arg}={argv[i + 1]}")
            i += 2
            continue
        out.append(arg)
        i += 1
    return out


def remap_from_arguments(args: argparse.Namespace) -> TopicRemap:
    """The remap of parsed ``--remap`` / ``--remap-file`` arguments (absent: none)."""
    return TopicRemap.combine(
        getattr(args, "remap_file", None) or (), getattr(args, "remap", None) or ()
    )
