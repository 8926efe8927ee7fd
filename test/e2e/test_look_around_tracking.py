"""End to end: a simulated look-around (two full turns inside the LOD4 room) through the graph
with one door fix; between turns the absolute pose node tracks the room's model edges, and the
overlay stays closer to the truth than on the IMU alone (both runs in this test)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e


@pytest.mark.timeout(420)
def test_one_fix_then_model_edge_tracking(
    tmp_path: Path, lod4_db: Path, ros_env: dict[str, str]
) -> None:
    cityar = [sys.executable, "-m", "cityar_tracker.cli"]
    bag = tmp_path / "look"
    subprocess.run(
        [
            *cityar, "simulate", str(lod4_db), "--scenario", "look-around", "--duration", "12",
            "--seed", "11", "--width", "640", "--height", "480", "--fps", "10",
            "--light", "good", "--out", str(bag),
        ],
        check=True,
        env=ros_env,
        capture_output=True,
        timeout=300,
    )  # fmt: skip
    scores = {}
    for name, extra in (("tracking", []), ("imu", ["--no-tracking"])):
        run = subprocess.run(
            [*cityar, "eval", str(bag), "--db", str(lod4_db), "--json", "--fixes", "1", *extra],
            env=ros_env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert run.returncode == 0, run.stderr[-4000:]
        scores[name] = json.loads(run.stdout.strip().splitlines()[-1])
    tracking, imu = scores["tracking"], scores["imu"]
    assert tracking["absolute_pose"]["n"] == 1 and imu["absolute_pose"]["n"] == 1
    assert tracking["tracked_pose"]["n"] >= 5, tracking
    assert imu["tracked_pose"]["n"] == 0
    # Two turns are too few for the gyro's scale error to grow (the 60 s look-around of the
    # README is where tracking pays most: p95 17 -> 4 px); here the IMU alone is off by ~2.7 px
    # median and the tracking halves it. The bounds leave room for a loaded 2-core machine.
    assert tracking["overlay"]["px_median"] < 0.7 * imu["overlay"]["px_median"], scores
    assert tracking["overlay"]["px_p95"] < 8.0, tracking
