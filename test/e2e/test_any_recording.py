"""End to end: `cityar demo` on a recording without ground truth whose topics are named otherwise
(the shipped door-approach bag without its /ground_truth/* topics, its IMU on /android/imu and its
camera on /cam/image/compressed), mapped back with `--remap` and `--remap-file`: the whole graph
runs, the .rrd and the report are written, the report gives the fixes and the augmented frames and
says the errors are not scored, and the demo exits 0."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from cityar_ros import topics
from cityar_testing.bag_fixtures import copy_bag

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
BAG = REPO / "bags" / "door_approach_lod4"
MODEL = REPO / "data" / "citygml" / "lod4_building_v2.gml"


@pytest.mark.timeout(240)
def test_demo_on_a_truth_free_recording_with_foreign_topic_names(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    bag = tmp_path / "phone_app"
    copy_bag(
        BAG,
        bag,
        drop_prefixes=("/ground_truth/",),
        rename={
            topics.IMU_RAW: "/android/imu",
            topics.CAMERA_IMAGE_COMPRESSED: "/cam/image/compressed",
        },
    )
    rules = tmp_path / "remap.yaml"
    rules.write_text("/cam/image/compressed: /phone/camera/image_raw/compressed\n")
    out = tmp_path / "out"
    run = subprocess.run(
        [
            sys.executable, "-m", "cityar_tracker.cli", "demo", "--bag", str(bag),
            "--model", str(MODEL), "--out", str(out),
            "--remap", "/android/imu:=/phone/imu/data_raw", "--remap-file", str(rules),
        ],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=200,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-4000:]
    assert "no ground truth in the bag: errors not scored" in run.stdout, run.stdout
    assert (out / "demo.rrd").stat().st_size > 0 and (out / "augmented.png").exists()
    report = (out / "report.md").read_text()
    assert "No ground truth in the bag: errors not scored" in report, report
    fixes = re.search(r"\| absolute-pose fixes \(door PnP\) \| (\d+) of (\d+) door runs", report)
    assert fixes and int(fixes[1]) > 0, report
    augmented = re.search(r"\| camera frames augmented \(logged to the \.rrd\) \| (\d+) %", report)
    assert augmented and int(augmented[1]) > 0, report
    scores = json.loads((out / "scores.json").read_text())
    assert scores["ground_truth"] is False and scores["absolute_pose"]["position_err_m"] is None
    # The fixes are what they are on the original recording: sub-pixel on the door's corners,
    # within the published-fix contract's σ.
    assert scores["fixes"]["residual_px_median"] < 1.0, scores["fixes"]
    assert scores["fixes"]["sigma_position_m_p95"] < 0.15, scores["fixes"]
    assert scores["augmented"]["n"] > 0 and scores["fused_coverage"] > 0, scores
