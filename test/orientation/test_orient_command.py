"""`cityar orient` end to end through the command line, against the core on the same samples."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from cityar_testing.motions import horizontal_turns
from cityar_testing.sensor_data import (
    AACHEN_LAT_DEG,
    AACHEN_LON_DEG,
    CRS,
    DAY,
    aachen_config,
    record,
)
from cityar_tracker.orientation.orientation_filter import estimate_orientation

CITYAR = [sys.executable, "-m", "cityar_tracker.cli"]


def write_csv(path: Path, rec, hold_mag: bool = True) -> None:
    """The contract's columns; the magnetometer either held on every row after its first reading
    or only on the rows of a new reading (empty cells between)."""
    mag_ut = rec.mag_t * 1e6
    if hold_mag:
        last = np.maximum.accumulate(np.where(~np.isnan(mag_ut[:, 0]), np.arange(len(mag_ut)), 0))
        mag_ut = mag_ut[last]
    data = np.column_stack([rec.stamp_ns * 1e-9, rec.accel_mps2, rec.gyro_radps, mag_ut])
    np.savetxt(
        path, data, fmt="%.17g", delimiter=",", header="t,ax,ay,az,gx,gy,gz,mx,my,mz", comments=""
    )


def test_cli_matches_the_core_with_grid_north(tmp_path):
    traj, _ = horizontal_turns(n_turns=1, lead_s=2.0)
    rec = record(traj, seed=4)
    csv_in, csv_out = tmp_path / "imu.csv", tmp_path / "q.csv"
    write_csv(csv_in, rec, hold_mag=False)
    args = [
        "orient",
        str(csv_in),
        "--out",
        str(csv_out),
        "--mode",
        "9d",
        "--rate",
        "200",
        "--mag-rate",
        "50",
        "--lat",
        str(AACHEN_LAT_DEG),
        "--lon",
        str(AACHEN_LON_DEG),
        "--alt",
        "200",
        "--date",
        DAY.isoformat(),
        "--crs",
        CRS,
    ]
    res = subprocess.run(CITYAR + args, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "dropped 0" in res.stderr
    lines = csv_out.read_text().splitlines()
    assert lines[0] == "t,qw,qx,qy,qz"
    out = np.loadtxt(csv_out, delimiter=",", skiprows=1)
    stamp_ns = np.round(np.loadtxt(csv_in, delimiter=",", skiprows=1)[:, 0] * 1e9).astype(np.int64)
    track = estimate_orientation(
        stamp_ns, rec.gyro_radps, rec.accel_mps2, rec.mag_t, aachen_config("9d")
    )
    assert out.shape == (rec.stamp_ns.size, 5)
    np.testing.assert_allclose(out[:, 1:], track.quat_map_from_imu, atol=2e-9)


def test_cli_reports_bad_input_without_a_traceback(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("time,ax\n0,1\n")
    res = subprocess.run(
        [*CITYAR, "orient", str(bad), "--out", str(tmp_path / "o.csv")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2
    assert f"{bad}:1: header must be t,ax,ay,az,gx,gy,gz,mx,my,mz" in res.stderr
    assert "Traceback" not in res.stderr
    res = subprocess.run(
        [*CITYAR, "orient", str(tmp_path / "none.csv"), "--out", "o.csv"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2 and "cannot read" in res.stderr


def test_cli_drops_and_counts_bad_rows(tmp_path):
    traj, _ = horizontal_turns(n_turns=1, lead_s=2.0)
    rec = record(traj, seed=4)
    csv_in, csv_out = tmp_path / "imu.csv", tmp_path / "q.csv"
    write_csv(csv_in, rec)
    lines = csv_in.read_text().splitlines()
    lines[50] = lines[50].split(",", 1)[0] + ",nan,0,9.8,0,0,0,,,"
    lines.insert(80, lines[79])  # a duplicate stamp
    csv_in.write_text("\n".join(lines) + "\n")
    res = subprocess.run(
        [*CITYAR, "orient", str(csv_in), "--out", str(csv_out), "--mode", "6d"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    assert "dropped 2 (non-finite 1, zero-norm 0, duplicate 1" in res.stderr
    out = np.loadtxt(csv_out, delimiter=",", skiprows=1)
    assert out.shape[0] == rec.stamp_ns.size - 1
    assert np.all(np.isfinite(out))
