"""Truth trajectories for the orientation and PDR tests (the thesis's experiments, simulated)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from cityar_sim.phone_sensors import Trajectory

TRUTH_RATE_HZ = 400.0
# Portrait, screen facing the user, camera looking ahead: phone y is Up, phone -z looks ahead.
UPRIGHT = Rotation.from_euler("x", 90, degrees=True)


def _smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


def resting(
    duration_s: float, yaw_deg: float = 30.0, tilt_deg: float = 10.0, rate_hz: float = 200.0
) -> Trajectory:
    """The phone on a tripod, upright, still for ``duration_s`` (truth at ``rate_hz``)."""
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    rot = (
        Rotation.from_euler("z", yaw_deg, degrees=True)
        * Rotation.from_euler("x", tilt_deg, degrees=True)
        * UPRIGHT
    )
    quat = np.tile(rot.as_quat(scalar_first=True), (t.size, 1))
    return Trajectory(t, np.tile([0.0, 0.0, 1.5], (t.size, 1)), quat)


def horizontal_turns(
    n_turns: int = 6,
    turn_s: float = 6.0,
    pause_s: float = 3.0,
    lead_s: float = 5.0,
    yaw0_deg: float = 30.0,
) -> tuple[Trajectory, np.ndarray]:
    """The thesis's moving test: a tripod turned a full circle about Up ``n_turns`` times with
    pauses. Returns the trajectory and the times (s) at the end of each pause after a turn."""
    period = turn_s + pause_s
    duration = lead_s + n_turns * period + 1.0
    t = np.arange(0.0, duration, 1.0 / TRUTH_RATE_HZ)
    u = (t - lead_s) / period
    k = np.floor(np.clip(u, 0.0, n_turns))
    frac = np.where(u >= n_turns, 0.0, (u - k) * period / turn_s)
    yaw = np.radians(yaw0_deg) + 2.0 * np.pi * (k + _smoothstep(frac))
    rot = Rotation.from_euler("z", yaw[:, None]) * UPRIGHT
    quat = rot.as_quat(scalar_first=True)
    ends = lead_s + np.arange(1, n_turns + 1) * period - 0.2
    return Trajectory(t, np.tile([0.0, 0.0, 1.5], (t.size, 1)), quat), ends


def walk(
    waypoints_xy_m: np.ndarray,
    speed_mps: float = 1.2,
    step_hz: float = 1.8,
    height_m: float = 1.4,
    start_pause_s: float = 2.0,
) -> tuple[Trajectory, np.ndarray]:
    """A pedestrian holding the phone upright in front, walking the polyline at ``speed_mps``
    with the vertical bounce and sway of steps, facing the walking direction (turns smoothed).
    Returns the trajectory and the true step times (s)."""
    pts = np.asarray(waypoints_xy_m, np.float64)
    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    s_knots = np.concatenate(([0.0], np.cumsum(seg_len)))
    walk_s = s_knots[-1] / speed_mps
    duration = start_pause_s + walk_s + 2.0
    t = np.arange(0.0, duration, 1.0 / TRUTH_RATE_HZ)
    # Ease in and out of walking so accelerations stay finite.
    tw = np.clip(t - start_pause_s, 0.0, walk_s)
    ramp = 1.0
    s = speed_mps * tw
    s = np.where(tw < ramp, speed_mps * tw * tw / (2 * ramp), s - speed_mps * ramp / 2)
    s = np.clip(s * s_knots[-1] / max(s.max(), 1e-9), 0.0, s_knots[-1])
    x = np.interp(s, s_knots, pts[:, 0])
    y = np.interp(s, s_knots, pts[:, 1])
    heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    seg_idx = np.clip(np.searchsorted(s_knots, s, side="right") - 1, 0, len(seg) - 1)
    yaw_raw = heading[seg_idx]
    # Smooth the heading (and position corners) with a 0.6 s moving average.
    win = int(0.6 * TRUTH_RATE_HZ)
    kernel = np.ones(win) / win
    pad = lambda v: np.pad(v, (win // 2, win - win // 2 - 1), mode="edge")  # noqa: E731
    yaw = np.convolve(pad(yaw_raw), kernel, mode="valid")
    x = np.convolve(pad(x), kernel, mode="valid")
    y = np.convolve(pad(y), kernel, mode="valid")
    phase = 2.0 * np.pi * step_hz * np.clip(t - start_pause_s, 0.0, walk_s)
    envelope = np.clip(np.minimum(t - start_pause_s, start_pause_s + walk_s - t) / 0.5, 0.0, 1.0)
    z = height_m + 0.03 * envelope * np.sin(phase)
    sway = 0.02 * envelope * np.sin(0.5 * phase)
    x = x - sway * np.sin(yaw)
    y = y + sway * np.cos(yaw)
    # Phone's -z looks ahead: facing yaw (from East) means rotating the upright phone by yaw - 90.
    pitch_bob = 0.03 * envelope * np.sin(phase + 0.5)
    rot = (
        Rotation.from_euler("z", (yaw - np.pi / 2)[:, None])
        * Rotation.from_euler("x", pitch_bob[:, None])
        * UPRIGHT
    )
    steps_t = start_pause_s + (np.arange(int(walk_s * step_hz)) + 0.25) / step_hz
    return Trajectory(t, np.stack([x, y, z], axis=1), rot.as_quat(scalar_first=True)), steps_t
