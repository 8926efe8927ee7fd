"""The LOD choice handed through the graph: `cityar launch --lod`, eval/demo's graph, the report."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from cityar_tracker.errors import TrackerError
from cityar_tracker.graph import launcher
from cityar_tracker.graph.demo_command import lod_text, report_markdown
from cityar_tracker.graph.eval_command import summary_lines
from cityar_tracker.graph.graph_scoring import PoseEstimates, RunData, score
from cityar_tracker.graph.launch_config import NodeSpec, load_config, with_store_lod
from cityar_tracker.graph.launcher import DEFAULT_CONFIG
from cityar_tracker.graph.pose_scoring import PoseTrack

BAG = Path(__file__).resolve().parents[2] / "bags" / "door_approach_lod4"


def _launch_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    launcher.add_arguments(parser)
    return parser.parse_args(list(argv))


def _store_lod(specs: list[NodeSpec]) -> object:
    (store,) = [s for s in specs if s.module == "cityar_store.store_node"]
    return store.parameters["lod"]


def test_launch_hands_the_lod_to_the_store_node_only() -> None:
    assert _store_lod(launcher.specs_from_arguments(_launch_args())) == -1
    specs = launcher.specs_from_arguments(_launch_args("--lod", "2"))
    assert _store_lod(specs) == 2
    assert all("lod" not in s.parameters for s in specs if s.name != "store")
    # An explicit parameter override is the last word.
    overridden = launcher.specs_from_arguments(_launch_args("--lod", "2", "--set", "store.lod=3"))
    assert _store_lod(overridden) == 3
    with pytest.raises(SystemExit):
        _launch_args("--lod", "5")


def test_an_lod_for_a_graph_without_a_store_is_refused() -> None:
    others = [s for s in load_config(DEFAULT_CONFIG) if s.name != "store"]
    assert with_store_lod(others, None) == others
    with pytest.raises(TrackerError, match=r"no node of the graph runs cityar_store\.store_node"):
        with_store_lod(others, 2)
    with pytest.raises(TrackerError, match="LOD 7"):
        with_store_lod(load_config(DEFAULT_CONFIG), 7)


def test_eval_and_demo_graph_pass_the_lod(tmp_path: Path) -> None:
    from cityar_tracker.graph.graph_run import graph_specs

    db = tmp_path / "city.sqlite"
    for lod, want in ((None, -1), (1, 1)):
        specs = graph_specs(BAG, db, tmp_path / "rec", None, 1.0, max_lod=lod)
        assert _store_lod(specs) == want


def test_the_reports_name_the_lod_choice_and_what_was_drawn() -> None:
    assert lod_text(None, [2, 3]) == "LOD highest, drawn 2..3"
    assert lod_text(2, [2, 2]) == "LOD <= 2, drawn 2"
    assert lod_text("highest", None) == "LOD highest, nothing drawn"
    result = _minimal_result()
    report = report_markdown(
        {**result, "lod": 3, "lods_drawn": [1, 3]}, Path("b"), 1.0, None, "no fused pose"
    )
    assert "| city model's LOD | LOD <= 3, drawn 1..3 (the augmented frame's selection) |" in report
    without_frame = report_markdown({**result, "lod": "highest"}, Path("b"), 1.0, None, "none")
    assert "LOD highest, nothing drawn (no augmented frame: what was drawn is not known)" in (
        without_frame
    )
    assert "model LOD:     2 (the store's choice)" in summary_lines({**result, "lod": 2})


def _minimal_result() -> dict:
    """A scored run with nothing in it (what `cityar eval` gives for an empty recording)."""
    return score(
        RunData(
            frames_ns=np.zeros(0, np.int64),
            camera=None,
            truth=None,
            absolute=PoseEstimates.empty(),
            tracked=PoseEstimates.empty(),
            fused=PoseTrack.from_lists([], [], []),
        )
    )
