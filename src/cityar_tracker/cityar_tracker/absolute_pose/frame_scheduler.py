"""When the absolute pose node works on a camera frame, and what it does with it: a door fix,
model-edge tracking, or nothing — and why. ROS-free: stamps are integer nanoseconds of data
time, wall time is ``time.monotonic()`` seconds handed in by the caller.

Frames wait in a queue until the orientation stream has reached their stamp (or has been silent
too long to wait for): under load that stream lags the camera (measured 0.2–4 s with the CPU
shared by benchmarks), and a frame used before it gets a stale gravity, no turn rate and a
tracking prior turned the wrong way. Of the frames ready at an event the newest is used, the
older ones are dropped; an automatic run happens at most ``rate_hz`` times per second of data
time (a bag replayed fast is limited alike), the re-detect on a grown fused position σ any time.
A door fix is skipped once the fix budget is spent or while the phone turns fast; tracking
stands in for a fix that is skipped or finds no door, unless the turn smears even the room's
edges.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import Enum
from typing import Generic, TypeVar

import numpy as np

from cityar_tracker.orientation.orientation_buffer import OrientationBuffer

FrameT = TypeVar("FrameT")

# What the rate-triggered runs name themselves in the logs.
RATE_TRIGGER = "rate"
# Later than any stamp: a frame compared with it is ready.
_NEVER_NS = 1 << 62
# An orientation sample farther than this from a frame's stamp is no prior for it (the filter
# publishes at the IMU's rate, 100-200 Hz): a frame let through because the stream went silent
# gets none, and no automatic run: a stale heading can make the door's far face win (the likely
# cause of one look-around fix 8 m off, seen once under load and not reproduced).
ORIENTATION_MAX_GAP_NS = 50_000_000


@dataclass(frozen=True)
class SchedulerConfig:
    """The automatic runs' thresholds (the node's parameters and constants).

    ``rate_hz`` (Hz of data time; 0 = off): at most this many automatic runs per second of the
    frames' stamps, so a frame is used once 1/rate has passed since the frame last used.
    ``max_position_sigma_m`` (m; 0 = off): re-detect when the fused pose's position σ grows past
    this, ``min_interval_s`` (s, wall time) after the last estimate at the earliest (a run
    takes a few hundred ms: the σ, published at IMU rate, would ask again meanwhile).
    ``max_fixes`` (count; 0 = never): stop the automatic door fixes after this many poses (the
    service's requests are always served and not counted).
    ``max_turn_rate_rad_per_s`` (rad/s; 0 = off): no door fix on a frame taken while the phone
    turns faster: it is smeared (90°/s × 10 ms ≈ 8 px here) and its stamp's error becomes a
    rotation error.
    ``edge_tracking``: track the room's model edges when a frame gives no fix.
    ``tracking_max_turn_rate_rad_per_s`` (rad/s): up to 1 rad/s the smeared edges still track
    (look-around, 4 s turns: 54 tracked poses instead of 40 at 0.5, overlay p95 6.2 -> 5.8 px on
    the worse gyro); beyond, none match.
    ``frame_queue`` (frames): kept while the orientation catches up (3 s at 10 fps; raw
    1280×720 frames: 80 MB at most).
    ``stream_silent_s`` (s, wall time): an orientation stream silent this long is dead or
    absent, and frames no longer wait for it.
    ``orientation_max_gap_ns`` (ns): a frame without an orientation sample this close to its
    stamp gets no automatic run (``ORIENTATION_MAX_GAP_NS`` says why).
    """

    rate_hz: float = 0.0
    max_position_sigma_m: float = 0.0
    min_interval_s: float = 1.0
    max_fixes: int = 0
    max_turn_rate_rad_per_s: float = 0.3
    edge_tracking: bool = True
    tracking_max_turn_rate_rad_per_s: float = 1.0
    frame_queue: int = 30
    stream_silent_s: float = 1.0
    orientation_max_gap_ns: int = ORIENTATION_MAX_GAP_NS

    @property
    def automatic(self) -> bool:
        """True when frames are queued for automatic runs (by rate or by σ)."""
        return self.rate_hz > 0 or self.max_position_sigma_m > 0


class Skip(Enum):
    """Why a ready frame is not used."""

    NOT_DUE = "less than 1/rate of data time since the frame last used"
    NO_ORIENTATION = "no orientation sample near the frame's stamp"
    NOTHING_WANTED = "no fix (budget spent or turning too fast) and no tracking"
    NO_CAMERA = "no camera_info received yet"


class Action(Enum):
    FIX = "fix"
    TRACK = "track"
    SKIP = "skip"


@dataclass(frozen=True)
class FrameDecision(Generic[FrameT]):
    """What to run on ``frame`` (stamp ``stamp_ns``): a door fix when ``fix``; model-edge
    tracking when ``track`` and no fix is found (or none is tried); nothing when ``skip`` says
    why. ``trigger`` names what asked (``"rate"`` or the σ that grew, for the logs);
    ``turn_rate_rad_per_s`` is the phone's turn rate at the stamp (rad/s)."""

    frame: FrameT
    stamp_ns: int
    trigger: str
    fix: bool = False
    track: bool = False
    skip: Skip | None = None
    turn_rate_rad_per_s: float = 0.0

    @property
    def action(self) -> Action:
        if self.skip is not None:
            return Action.SKIP
        return Action.FIX if self.fix else Action.TRACK


class FrameScheduler(Generic[FrameT]):
    """The queue of frames waiting for the orientation, and the policy of the automatic runs.

    ``orientations`` is the node's buffer of orientation samples (the scheduler adds to it in
    ``add_orientation``; others may read it). Each event returns the decision on the newest
    frame it made ready, or None when it made none ready. Set ``camera_known`` once a camera
    model has been received: until then no frame is used."""

    def __init__(self, config: SchedulerConfig, orientations: OrientationBuffer) -> None:
        self.config = config
        self.orientations = orientations
        self.camera_known = False
        self.fixes = 0
        self._frames: deque[tuple[int, FrameT]] = deque(maxlen=config.frame_queue)
        self._last_frame_ns = -_NEVER_NS
        self._orientation_heard_s = -math.inf
        self._last_estimate_s = -math.inf

    def __len__(self) -> int:
        """The frames waiting."""
        return len(self._frames)

    def add_frame(self, frame: FrameT, stamp_ns: int, now_s: float) -> FrameDecision[FrameT] | None:
        """A camera frame arrived (wall time ``now_s``); queued only when automatic runs are on."""
        if not self.config.automatic:
            return None
        self._frames.append((stamp_ns, frame))
        return self._next(RATE_TRIGGER, now_s)

    def add_orientation(
        self, stamp_ns: int, q_world_from_imu_wxyz: np.ndarray, now_s: float
    ) -> FrameDecision[FrameT] | None:
        """An orientation sample (w, x, y, z) arrived (wall time ``now_s``)."""
        self.orientations.add(stamp_ns, q_world_from_imu_wxyz)
        self._orientation_heard_s = now_s
        return self._next(RATE_TRIGGER, now_s) if self._frames else None

    def fused_sigma(self, sigma_m: float, now_s: float) -> FrameDecision[FrameT] | None:
        """The fused pose's position σ (m) arrived: past ``max_position_sigma_m``, and
        ``min_interval_s`` after the last estimate, the newest ready frame is used whatever the
        rate."""
        cfg = self.config
        if cfg.max_position_sigma_m <= 0:
            return None
        if sigma_m > cfg.max_position_sigma_m and (
            now_s - self._last_estimate_s >= cfg.min_interval_s
        ):
            return self._next(f"fused position sigma {sigma_m:.2f} m", now_s, ignore_rate=True)
        return None

    def estimated(self, now_s: float) -> None:
        """A door fix was tried (automatic or requested) at wall time ``now_s``."""
        self._last_estimate_s = now_s

    def count_fix(self, success: bool) -> None:
        """An automatic door fix ended; a pose found spends one of ``max_fixes``."""
        self.fixes += int(success)

    def _reached_ns(self, now_s: float) -> int:
        """The newest stamp the orientation has reached; a stream silent for
        ``stream_silent_s`` (or never heard) is not waited for."""
        if now_s - self._orientation_heard_s < self.config.stream_silent_s and len(
            self.orientations
        ):
            return self.orientations.newest_stamp_ns()
        return _NEVER_NS

    def _next(
        self, trigger: str, now_s: float, ignore_rate: bool = False
    ) -> FrameDecision[FrameT] | None:
        reached = self._reached_ns(now_s)
        newest = None
        while self._frames and self._frames[0][0] <= reached:
            newest = self._frames.popleft()
        if newest is None:
            return None
        stamp_ns, frame = newest
        cfg = self.config
        if (
            not ignore_rate
            and cfg.rate_hz > 0
            and stamp_ns - self._last_frame_ns < 1e9 / cfg.rate_hz
        ):
            return FrameDecision(frame, stamp_ns, trigger, skip=Skip.NOT_DUE)
        turn = self.orientations.turn_rate_rad_per_s(stamp_ns)
        if (
            len(self.orientations)
            and self.orientations.nearest(stamp_ns, cfg.orientation_max_gap_ns) is None
        ):
            return FrameDecision(frame, stamp_ns, trigger, skip=Skip.NO_ORIENTATION)
        fix = not (cfg.max_fixes and self.fixes >= cfg.max_fixes)
        fix = fix and not (cfg.max_turn_rate_rad_per_s > 0 and turn > cfg.max_turn_rate_rad_per_s)
        track = cfg.edge_tracking and turn <= cfg.tracking_max_turn_rate_rad_per_s
        skip = None
        if not (fix or track):
            skip = Skip.NOTHING_WANTED
        elif not self.camera_known:
            skip = Skip.NO_CAMERA
        if skip is not None:
            return FrameDecision(frame, stamp_ns, trigger, skip=skip, turn_rate_rad_per_s=turn)
        self._last_frame_ns = stamp_ns
        return FrameDecision(frame, stamp_ns, trigger, fix, track, turn_rate_rad_per_s=turn)
