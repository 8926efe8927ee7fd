"""`cityar launch --use-sim-time`: every node of the graph gets ``use_sim_time: true`` in the
parameter file it is started with, its other parameters unchanged."""

from __future__ import annotations

from pathlib import Path

import yaml

from cityar_tracker.graph.launch_config import load_config, with_sim_time
from cityar_tracker.graph.launcher import DEFAULT_CONFIG, Launcher


def test_every_node_gets_use_sim_time_and_keeps_its_parameters() -> None:
    specs = load_config(DEFAULT_CONFIG)
    timed = with_sim_time(specs)
    assert [s.name for s in timed] == [s.name for s in specs]
    for before, after in zip(specs, timed, strict=True):
        assert after.parameters == {**before.parameters, "use_sim_time": True}
        assert "use_sim_time" not in before.parameters  # the config itself is left as it is


def test_the_parameter_reaches_the_nodes_parameter_file() -> None:
    spec = with_sim_time(load_config(DEFAULT_CONFIG))[0]
    graph = Launcher([spec], env={})  # holds the parameter files' folder
    command = graph.command(spec)
    params_file = Path(command[command.index("--params-file") + 1])
    assert yaml.safe_load(params_file.read_text())["/**"]["ros__parameters"]["use_sim_time"]
