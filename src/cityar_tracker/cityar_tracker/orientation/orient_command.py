"""`cityar orient IN.csv --out OUT.csv [--mode 6d|9d] [--rate HZ]`: the orientation filter offline.

The IMU and magnetometer rates are estimated from the stamps as the orientation node does
(``sample_rate``), so the command and a replay through the node agree; ``--rate`` /
``--mag-rate`` fix them instead.

IN columns ``t,ax,ay,az,gx,gy,gz,mx,my,mz`` (s, m/s², rad/s, µT), axes of ``phone_imu``. A row's
magnetometer cells are a new reading when they are filled and do not repeat the row above
exactly (a CSV may hold the last reading on every row); empty or NaN cells mean no new reading. OUT ``t,qw,qx,qy,qz``: ``phone_imu`` → ENU world, one row per
kept sample. The world's north is magnetic north in 9D unless ``--lat/--lon`` give the place
(then true north, declination from the WMM) and ``--crs`` the model CRS (then grid north, the
``map`` frame); in 6D without a magnetometer the heading is relative to the start. Dropped
samples (bad values, stamps out of order) are reported on stderr.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import sys
from pathlib import Path

import numpy as np

from cityar_tracker.errors import TrackerError
from cityar_tracker.orientation.magnetic_model import (
    HeadingCorrection,
    declination_rad,
    magnetic_reference,
    meridian_convergence_rad,
)
from cityar_tracker.orientation.orientation_filter import (
    MODES,
    OrientationFilterConfig,
    estimate_orientation,
)

COLUMNS = ("t", "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("csv_in", type=Path, metavar="IN.csv", help="t,ax,ay,az,gx,gy,gz,mx,my,mz")
    parser.add_argument("--out", type=Path, required=True, metavar="OUT.csv", help="t,qw,qx,qy,qz")
    parser.add_argument("--mode", choices=MODES, default="9d", help="6d relative, 9d absolute")
    parser.add_argument(
        "--rate",
        type=float,
        default=None,
        metavar="HZ",
        help="fixed IMU rate (default: estimated from the stamps as they come)",
    )
    parser.add_argument(
        "--mag-rate",
        type=float,
        default=None,
        metavar="HZ",
        help="fixed magnetometer rate (default: estimated from the new readings' rows)",
    )
    parser.add_argument("--lat", type=float, default=None, help="latitude (deg, WGS84)")
    parser.add_argument("--lon", type=float, default=None, help="longitude (deg, WGS84)")
    parser.add_argument("--alt", type=float, default=0.0, help="height (m) for the WMM")
    parser.add_argument(
        "--date",
        type=dt.date.fromisoformat,
        default=None,
        help="date for the WMM, YYYY-MM-DD (default: today)",
    )
    parser.add_argument("--crs", default=None, help="model CRS for grid north, e.g. EPSG:25832")
    parser.add_argument(
        "--smoothing-tau",
        type=float,
        default=0.0,
        metavar="S",
        help="EWMA output smoothing time constant (thesis eq 2.27), 0 = off",
    )


def read_imu_csv(path: Path) -> np.ndarray:
    """The CSV as an (N, 10) float array in the COLUMNS order; empty cells are NaN."""
    try:
        with path.open(newline="") as f:
            reader = csv.reader(f)
            header = [h.strip() for h in next(reader, [])]
            if tuple(header) != COLUMNS:
                raise TrackerError(
                    f"{path}:1: header must be {','.join(COLUMNS)}, not {','.join(header)}"
                )
            rows = []
            for line_no, row in enumerate(reader, start=2):
                if not row:
                    continue
                if len(row) != len(COLUMNS):
                    raise TrackerError(
                        f"{path}:{line_no}: {len(row)} columns, expected {len(COLUMNS)}"
                    )
                try:
                    rows.append([float(c) if c.strip() else np.nan for c in row])
                except ValueError as err:
                    raise TrackerError(f"{path}:{line_no}: not a number: {err}") from None
    except OSError as err:
        raise TrackerError(f"cannot read {path}: {err.strerror}") from None
    if not rows:
        raise TrackerError(f"{path}: no samples")
    return np.array(rows, dtype=np.float64)


def new_mag_rows(mag_ut: np.ndarray) -> np.ndarray:
    """(N, 3) µT cells → (N, 3) Tesla with NaN rows where no new reading came."""
    filled = ~np.isnan(mag_ut).any(1)
    repeat = np.zeros(filled.shape, bool)
    repeat[1:] = filled[:-1] & (mag_ut[1:] == mag_ut[:-1]).all(1)
    out = np.full(mag_ut.shape, np.nan)
    new = filled & ~repeat
    out[new] = mag_ut[new] * 1e-6
    return out


def _check_seconds(stamp_ns: np.ndarray, path: Path) -> None:
    """Refuses stamps whose median interval is no IMU's (1 Hz to 10 kHz): column t in ms or µs."""
    d = np.diff(np.sort(stamp_ns))
    d = d[d > 0]
    if d.size and not 1.0 <= 1e9 / float(np.median(d)) <= 10_000.0:
        raise TrackerError(
            f"{path}: the samples come at {1e9 / float(np.median(d)):g} Hz; column t must be in "
            "seconds (or give --rate)"
        )


def _heading(args) -> tuple[HeadingCorrection, object]:
    if (args.lat is None) != (args.lon is None):
        raise TrackerError("give --lat and --lon together")
    if args.lat is None:
        if args.crs is not None:
            raise TrackerError("--crs needs --lat/--lon for the meridian convergence")
        return HeadingCorrection(), None
    when = args.date or dt.date.today()
    corr = HeadingCorrection(
        declination_rad=declination_rad(args.lat, args.lon, args.alt, when),
        meridian_convergence_rad=(
            0.0 if args.crs is None else meridian_convergence_rad(args.lat, args.lon, args.crs)
        ),
    )
    return corr, magnetic_reference(args.lat, args.lon, args.alt, when)


def run(args: argparse.Namespace) -> int:
    try:
        data = read_imu_csv(args.csv_in)
        stamp_ns = np.round(data[:, 0] * 1e9).astype(np.int64)
        mag_t = new_mag_rows(data[:, 7:10])
        if args.rate is None:
            _check_seconds(stamp_ns, args.csv_in)
        heading, reference = _heading(args)
        config = OrientationFilterConfig(
            rate_hz=args.rate,
            mag_rate_hz=args.mag_rate,
            mode=args.mode,
            heading=heading,
            mag_reference=reference,
            smoothing_tau_s=args.smoothing_tau,
        )
        track = estimate_orientation(stamp_ns, data[:, 4:7], data[:, 1:4], mag_t, config)
        out = np.column_stack([track.stamp_ns * 1e-9, track.quat_map_from_imu])
        try:
            np.savetxt(
                args.out, out, fmt="%.9f", delimiter=",", header="t,qw,qx,qy,qz", comments=""
            )
        except OSError as err:
            raise TrackerError(f"cannot write {args.out}: {err.strerror}") from None
    except TrackerError as err:
        print(f"cityar orient: {err}", file=sys.stderr)
        return 2
    d = track.drops
    print(
        f"cityar orient: {track.stamp_ns.size} samples ({args.mode}); {track.rates.describe()}; "
        f"dropped {d.dropped} (non-finite {d.non_finite}, zero-norm {d.zero_norm}, duplicate "
        f"{d.duplicate}, out-of-order {d.out_of_order}), gaps {d.gap}, restarts {d.restart}, "
        f"bad mag {d.mag_invalid}",
        file=sys.stderr,
    )
    return 0
