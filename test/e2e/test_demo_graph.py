"""End to end: the demo graph (every node its own process, real DDS) on the shipped door-approach
bag, through `cityar eval --rrd`: the .rrd holds an augmented frame for the camera frames after the
first fix, and the poses are within bounds of the simulator's truth."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cityar_render.rerun_logger import ENTITY_AUGMENTED, rrd_row_counts

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
BAG = REPO / "bags" / "door_approach_lod4"
MODEL = REPO / "data" / "citygml" / "lod4_building_v2.gml"


@pytest.mark.timeout(420)
def test_demo_graph_on_the_shipped_bag(tmp_path: Path, ros_env: dict[str, str]) -> None:
    cityar = [sys.executable, "-m", "cityar_tracker.cli"]
    db = tmp_path / "lod4.sqlite"
    subprocess.run(
        [*cityar, "import", str(MODEL), "--db", str(db)],
        check=True,
        env=ros_env,
        capture_output=True,
    )
    rrd = tmp_path / "demo.rrd"
    run = subprocess.run(
        [
            *cityar,
            "eval",
            str(BAG),
            "--db",
            str(db),
            "--json",
            "--rrd",
            str(rrd),
            "--keep",
            str(tmp_path / "run"),
            "--rate",
            "0.5",
        ],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert run.returncode == 0, run.stderr[-4000:]
    scores = json.loads(run.stdout.strip().splitlines()[-1])
    frames = scores["frames"]
    assert frames >= 100
    # The door is first 8.8 m away: a fix comes once the pose is certain enough to be published
    # (AbsolutePoseConfig's σ limits, and no other reading of the door's outline as good and
    # further off than a fix may be: 5.2 s into the bag, 3.1 s before that test), from then on
    # every frame has a fused pose, and every camera frame with a fused pose is augmented and
    # logged (a few may fall between the first fix and the renderer's scene arriving).
    assert scores["first_fix_s"] is not None and scores["first_fix_s"] < 6.5, scores
    augmented = rrd_row_counts(rrd).get("/" + ENTITY_AUGMENTED, 0)
    fused_frames = scores["overlay"]["n"]
    assert fused_frames >= 0.8 * scores["frames_from_first_fix"], scores
    assert augmented >= 0.8 * fused_frames, (augmented, scores)
    # Bounds a little above what the graph measures on this bag (see the README's numbers):
    # regressions fail, load on a 2-core CI machine does not.
    absolute, fused = scores["absolute_pose"], scores["fused"]
    assert absolute["n"] >= 10, scores
    assert absolute["wrong"] == 0, scores
    assert absolute["position_err_m_median"] < 0.05, scores
    assert absolute["rotation_err_deg_median"] < 0.5, scores
    assert fused["position_err_m_median"] < 0.25, scores
    assert fused["rotation_err_deg_median"] < 1.5, scores
    assert scores["overlay"]["px_median"] < 15.0, scores
