"""The launch config parser and overrides: good files parse, bad ones name the file and the node."""

from __future__ import annotations

from pathlib import Path

import pytest

from cityar_tracker.errors import TrackerError
from cityar_tracker.graph.launch_config import load_config
from cityar_tracker.graph.launcher import DEFAULT_CONFIG, Launcher, apply_overrides


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "graph.yaml"
    path.write_text(text)
    return path


def test_parses_nodes_parameters_and_remaps(tmp_path: Path) -> None:
    specs = load_config(
        _write(
            tmp_path,
            """
store:
  launch: {node: cityar_store.store_node, remap: {/a: /b}, max_restarts: 3}
  ros__parameters: {db: x.sqlite, radius_m: 100.0}
player:
  launch: {node: cityar_tracker.graph.bag_player, args: [bags/demo], required: true, respawn: false}
""",
        )
    )
    assert [s.name for s in specs] == ["store", "player"]
    assert specs[0].remap == {"/a": "/b"}
    assert specs[0].parameters == {"db": "x.sqlite", "radius_m": 100.0}
    assert specs[0].max_restarts == 3
    assert specs[1].required and not specs[1].respawn
    assert specs[1].args == ("bags/demo",)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("", "expected a mapping"),
        ("a: [1, 2", "not valid YAML"),
        ("store: {ros__parameters: {}}", "launch.node"),
        ("store: {launch: {node: m, bogus: 1}}", "unknown launch keys"),
        ("store: {launch: {node: m}, extra: 1}", "unknown keys"),
        ("'bad name': {launch: {node: m}}", "node name"),
    ],
)
def test_bad_configs_are_clear_errors(tmp_path: Path, text: str, needle: str) -> None:
    with pytest.raises(TrackerError, match=needle) as info:
        load_config(_write(tmp_path, text))
    assert "graph.yaml" in str(info.value)


def test_overrides_and_command_line(tmp_path: Path) -> None:
    specs = load_config(
        _write(tmp_path, "store: {launch: {node: cityar_store.store_node, remap: {/a: /b}}}")
    )
    specs = apply_overrides(specs, ["store.db=out/x.sqlite", "store.radius_m=50"])
    assert specs[0].parameters == {"db": "out/x.sqlite", "radius_m": 50}
    launcher = Launcher(specs, env={})
    cmd = launcher.command(specs[0])
    assert cmd[1:3] == ["-m", "cityar_store.store_node"]
    assert cmd[cmd.index("--ros-args") + 1 :][:2] == ["-r", "__node:=store"]
    assert "/a:=/b" in cmd
    params = Path(cmd[cmd.index("--params-file") + 1]).read_text()
    assert "ros__parameters" in params and "out/x.sqlite" in params
    with pytest.raises(TrackerError, match="no node 'nope'"):
        apply_overrides(specs, ["nope.x=1"])
    with pytest.raises(TrackerError, match=r"NODE\.PARAM=VALUE"):
        apply_overrides(specs, ["store=1"])


def test_missing_config_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(TrackerError, match="cannot read launch config"):
        load_config(tmp_path / "absent.yaml")
    assert DEFAULT_CONFIG.name == "graph.yaml"


def test_eval_graph_limits_the_automatic_fixes(tmp_path: Path) -> None:
    from cityar_tracker.graph.graph_run import graph_specs

    db = tmp_path / "city.sqlite"
    bag = Path(__file__).resolve().parents[2] / "bags" / "door_approach_lod4"
    by_name = {s.name: s for s in graph_specs(bag, db, tmp_path / "rec", None, 1.0, max_fixes=1)}
    assert by_name["absolute_pose"].parameters["max_fixes"] == 1
    assert by_name["absolute_pose"].parameters["db"] == str(db)
    assert "render" not in by_name and {"player", "recorder"} <= set(by_name)
    unlimited = {s.name: s for s in graph_specs(bag, db, tmp_path / "rec", None, 1.0)}
    assert "max_fixes" not in unlimited["absolute_pose"].parameters
