"""Topic remapping (`--remap FROM:=TO`, `--remap-file`): parsing, bad syntax named by its argument,
precedence, checks against a recording and the graph's inputs, and what the player is handed."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from cityar_ros import topics
from cityar_testing.bag_fixtures import copy_bag
from cityar_tracker.cli import main
from cityar_tracker.errors import TrackerError
from cityar_tracker.graph.topic_remap import (
    TopicRemap,
    add_remap_arguments,
    joined_remap_arguments,
    load_rules,
    parse_rule,
    remap_from_arguments,
)

REPO = Path(__file__).resolve().parents[2]
BAG = REPO / "bags" / "door_approach_lod4"
RENAMED = {
    topics.IMU_RAW: "/android/imu",
    topics.CAMERA_IMAGE_COMPRESSED: "/cam/image/compressed",
}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="test", exit_on_error=False)
    add_remap_arguments(parser)
    return parser


def test_a_rule_is_two_topic_names_around_the_separator() -> None:
    assert parse_rule("/android/imu:=/phone/imu/data_raw") == ("/android/imu", topics.IMU_RAW)
    assert parse_rule(" /a/b_2 := /c ") == ("/a/b_2", "/c")


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("/a=/b", "is not FROM:=TO"),
        ("/a:=/b:=/c", "is not FROM:=TO"),
        ("/a:=", "TO '' is not a topic name"),
        ("android/imu:=/b", "FROM 'android/imu' is not a topic name"),
        ("/a:=/b/2x", "TO '/b/2x' is not a topic name"),
        ("/a//b:=/c", "FROM '/a//b' is not a topic name"),
        ("/a:=/a", "maps /a onto itself"),
    ],
)
def test_bad_rules_say_what_is_wrong(text: str, says: str) -> None:
    with pytest.raises(TrackerError, match=says):
        parse_rule(text)


def test_bad_syntax_on_the_command_line_names_the_argument(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["eval", "bag", "--db", "db", "--remap", "/android/imu=/phone/imu/data_raw"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "argument --remap: '/android/imu=/phone/imu/data_raw' is not FROM:=TO" in err
    with pytest.raises(SystemExit) as stop:
        main(["play", "bag", "--remap-file", "/no/such/remap.yaml"])
    assert stop.value.code == 2
    assert "argument --remap-file: cannot read /no/such/remap.yaml" in capsys.readouterr().err


def test_remap_files(tmp_path: Path) -> None:
    good = tmp_path / "remap.yaml"
    good.write_text("# recording: contract\n/android/imu: /phone/imu/data_raw\n/cam: /c\n")
    assert load_rules(good) == {"/android/imu": topics.IMU_RAW, "/cam": "/c"}
    for text, says in (
        ("- /a:=/b\n", "expected one mapping"),
        ("", "expected one mapping"),
        ("/a: 3\n", "is not topic: topic"),
        ("/a: b\n", "TO 'b' is not a topic name"),
        ("/a: [/b\n", "is not YAML"),
    ):
        bad = tmp_path / "bad.yaml"
        bad.write_text(text)
        with pytest.raises(TrackerError, match=says) as err:
            load_rules(bad)
        assert str(bad) in str(err.value)


def test_the_command_line_overrides_the_file_and_may_not_contradict_itself(
    tmp_path: Path,
) -> None:
    f = tmp_path / "remap.yaml"
    f.write_text("/a: /from_file\n/b: /b_file\n")
    args = _parser().parse_args(["--remap-file", str(f), "--remap", "/a:=/from_cli"])
    assert remap_from_arguments(args).rules == {"/a": "/from_cli", "/b": "/b_file"}
    assert remap_from_arguments(_parser().parse_args([])).rules == {}
    with pytest.raises(TrackerError, match="gives /a two targets: /x and /y"):
        remap_from_arguments(_parser().parse_args(["--remap", "/a:=/x", "--remap", "/a:=/y"]))


def test_checks_against_the_recording() -> None:
    remap = TopicRemap({"/android/imu": topics.IMU_RAW})
    assert remap.published("/android/imu") == topics.IMU_RAW
    assert remap.published(topics.MAG) == topics.MAG
    assert remap.recorded(topics.IMU_RAW, ["/android/imu", topics.MAG]) == "/android/imu"
    assert remap.recorded(topics.FIX, ["/android/imu"]) is None
    remap.check(["/android/imu", topics.MAG], "bag")
    with pytest.raises(TrackerError, match=r"names /android/imu, not in bag \(its topics: /x\)"):
        remap.check(["/x"], "bag")
    with pytest.raises(TrackerError, match="/android/imu and /phone/imu/data_raw of bag would"):
        remap.check(["/android/imu", topics.IMU_RAW], "bag")


def test_a_launched_player_keeps_its_rules() -> None:
    """rcl strips a lone FROM:=TO from a node's arguments: the rules travel as one token."""
    remap = TopicRemap({"/a": "/b", "/c": "/d"})
    assert remap.as_arguments() == ["--remap=/a:=/b", "--remap=/c:=/d"]
    argv = [
        "p",
        "bag",
        "--remap",
        "/a:=/b",
        "--remap-file",
        "f.yaml",
        "--ros-args",
        "--remap",
        "x:=y",
    ]
    assert joined_remap_arguments(argv) == [
        "p", "bag", "--remap=/a:=/b", "--remap-file=f.yaml", "--ros-args", "--remap", "x:=y",
    ]  # fmt: skip
    args = _parser().parse_args(remap.as_arguments())
    assert remap_from_arguments(args) == remap


def test_the_graph_plays_only_what_it_reads_under_the_contracts_names(tmp_path: Path) -> None:
    from cityar_tracker.graph.graph_run import graph_specs, phone_topics

    bag = tmp_path / "renamed"
    copy_bag(BAG, bag, rename=RENAMED)
    remap = TopicRemap({v: k for k, v in RENAMED.items()})
    played = phone_topics(bag, remap)
    # The truth and whatever the graph does not read stay in the bag.
    assert played == sorted(
        ["/android/imu", "/cam/image/compressed", topics.CAMERA_INFO, topics.MAG]
    )
    # Not remapped, the renamed topics are foreign ones: not played.
    assert phone_topics(bag) == [topics.CAMERA_INFO, topics.MAG]
    truth_only = tmp_path / "truth_only"
    copy_bag(BAG, truth_only, drop_prefixes=("/phone/",))
    with pytest.raises(TrackerError, match=r"none of the topics the graph reads.*--remap"):
        phone_topics(truth_only)
    with pytest.raises(TrackerError, match="the graph does not read /phone/imu/data"):
        phone_topics(bag, TopicRemap({"/android/imu": "/phone/imu/data"}))
    elsewhere = TopicRemap({**remap.rules, topics.TRUTH_IMU_POSE: "/truth_elsewhere"})
    with pytest.raises(TrackerError, match="does not read /truth_elsewhere"):
        phone_topics(bag, elsewhere)
    specs = {
        s.name: s
        for s in graph_specs(bag, tmp_path / "db", tmp_path / "rec", None, 1.0, remap=remap)
    }
    args = specs["player"].args
    assert "--remap=/android/imu:=/phone/imu/data_raw" in args
    assert "--remap=/cam/image/compressed:=/phone/camera/image_raw/compressed" in args
    assert list(args[args.index("--topics") + 1 :]) == played
