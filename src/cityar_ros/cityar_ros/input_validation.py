"""The one validation layer at every node's edge, free of ROS: what a message's converted data
must be before a core sees it, and the reason it is dropped when it is not.

Every node shell and the pose service run their inputs through this module: content checks (a
function per kind of data, returning a :class:`DropReason` or None) and the stamp policy
(:class:`InputStamps`, one per node, over all its input streams). A dropped message is counted
by input and reason (:class:`DropCounts`); the node goes on. The counts go out on
``/diagnostics`` (``diagnostic_status``; the shell publishes them).

Stamp policy (integer ns; one data time per node, the newest stamp it accepted on any input):

- equal to the stream's newest accepted stamp: ``duplicate``; before it by up to
  ``jump_back_ns``: ``backwards``;
- before it by more: a jump back candidate, dropped as ``backwards``; when the stream's next
  stamp follows the candidate within ``jump_back_ns`` the stream started over (a looped bag, a
  replay run again, a restarted phone app): :attr:`StampVerdict.RESTART`, accepted, and every
  stream of the node starts afresh — the node resets its state, as ROS nodes do on a ``/clock``
  jump. One corrupt stamp costs one message, never a reset;
- more than ``future_ns`` after the node's data time: ``future``, and never the new data time;
  confirmed by the stream's next stamp in the same way, it is a jump forward (accepted);
- more than ``clock_future_ns`` after the node's clock (when the clock is set, > 0): ``future``,
  always (the clock is the authority; the tolerance is wide because simulated bags carry
  stamps of a fixed date and phone clocks are off by seconds).

Images: the pixel budget is read from the JPEG or PNG header before decoding
(``compressed_image_problem``), so a decompression bomb (a few kB claiming gigapixels) is never
decoded.
"""

from __future__ import annotations

import enum
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np


class DropReason(enum.StrEnum):
    """Why an input was dropped (the names on ``/diagnostics`` and in the eval report)."""

    NON_FINITE = "non_finite"  # NaN or inf in a value
    NOT_A_ROTATION = "not_a_rotation"  # a quaternion that is no unit quaternion (zero, garbage)
    BAD_COVARIANCE = "bad_covariance"  # non-finite or negative variances
    OUT_OF_RANGE = "out_of_range"  # a latitude / longitude outside the globe
    EMPTY_IMAGE = "empty_image"  # no bytes, or a size of zero
    TRUNCATED_IMAGE = "truncated_image"  # fewer bytes than the size says
    SIZE_MISMATCH = "size_mismatch"  # size, step, encoding or format disagree
    UNKNOWN_ENCODING = "unknown_encoding"  # a raw encoding / compressed format not supported
    PIXEL_BUDGET = "pixel_budget"  # more pixels than the budget (decompression bomb)
    UNDECODABLE = "undecodable"  # a header or payload that does not decode
    BAD_CAMERA_MATRIX = "bad_camera_matrix"  # NaN or zero K, size zero, non-finite distortion
    STAMP_BACKWARDS = "stamp_backwards"
    STAMP_DUPLICATE = "stamp_duplicate"
    STAMP_FUTURE = "stamp_future"
    UNKNOWN_FRAME = "unknown_frame"  # header.frame_id not the one the input must be in


# A phone's camera is 12-50 Mpx; anything past this is no camera frame (a bomb, a bug).
DEFAULT_PIXEL_BUDGET = 50_000_000
# |q| beyond 1 ± this is no attitude (a publisher's garbage, not float rounding).
UNIT_QUATERNION_TOLERANCE = 1e-3
# Raw encodings the decoder takes (``image_messages``) and their bytes per pixel.
RAW_BYTES_PER_PIXEL = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}


def finite_problem(*values: Iterable[float] | float) -> DropReason | None:
    """``non_finite`` when any of the values (scalars or arrays) is NaN or inf."""
    for v in values:
        if not np.isfinite(v).all():
            return DropReason.NON_FINITE
    return None


def quaternion_problem(q_wxyz: Iterable[float]) -> DropReason | None:
    """A quaternion (any component order) that is no attitude: non-finite or not unit."""
    q = np.asarray(list(q_wxyz), np.float64)
    if not np.all(np.isfinite(q)):
        return DropReason.NON_FINITE
    if abs(np.linalg.norm(q) - 1.0) > UNIT_QUATERNION_TOLERANCE:
        return DropReason.NOT_A_ROTATION
    return None


def covariance_problem(covariance: Iterable[float], n: int) -> DropReason | None:
    """An n×n covariance (row-major) that is no covariance: wrong size, non-finite, a negative
    variance."""
    cov = np.asarray(list(covariance), np.float64)
    if cov.size != n * n or not np.all(np.isfinite(cov)):
        return DropReason.BAD_COVARIANCE
    if np.any(np.diag(cov.reshape(n, n)) < 0):
        return DropReason.BAD_COVARIANCE
    return None


def pose_problem(
    position_m: Iterable[float],
    q_xyzw: Iterable[float],
    covariance_6x6: Iterable[float] | None = None,
) -> DropReason | None:
    """A pose (position m, quaternion) and, when given, its 6×6 covariance."""
    return (
        finite_problem(list(position_m))
        or quaternion_problem(q_xyzw)
        or (None if covariance_6x6 is None else covariance_problem(covariance_6x6, 6))
    )


def fix_problem(latitude_deg: float, longitude_deg: float) -> DropReason | None:
    """A GNSS fix's place (WGS84 deg); the altitude may be NaN (unknown, REP-145)."""
    if finite_problem(latitude_deg, longitude_deg):
        return DropReason.NON_FINITE
    if not (-90.0 <= latitude_deg <= 90.0 and -180.0 <= longitude_deg <= 180.0):
        return DropReason.OUT_OF_RANGE
    return None


def camera_info_problem(
    k: Iterable[float], width: int, height: int, d: Iterable[float]
) -> DropReason | None:
    """A CameraInfo that is no calibration: K non-finite or fx, fy not > 0, a size of zero,
    non-finite distortion."""
    kk = np.asarray(list(k), np.float64)
    if kk.size != 9 or not np.all(np.isfinite(kk)) or kk[0] <= 0 or kk[4] <= 0:
        return DropReason.BAD_CAMERA_MATRIX
    if width <= 0 or height <= 0 or finite_problem(list(d)):
        return DropReason.BAD_CAMERA_MATRIX
    return None


def raw_image_problem(
    encoding: str,
    width: int,
    height: int,
    step: int,
    data_bytes: int,
    pixel_budget: int = DEFAULT_PIXEL_BUDGET,
) -> DropReason | None:
    """A sensor_msgs/Image whose fields disagree with its data (sizes in px, step and data in
    bytes)."""
    if encoding not in RAW_BYTES_PER_PIXEL:
        return DropReason.UNKNOWN_ENCODING
    if width <= 0 or height <= 0 or data_bytes == 0:
        return DropReason.EMPTY_IMAGE
    if width * height > pixel_budget:
        return DropReason.PIXEL_BUDGET
    if step < width * RAW_BYTES_PER_PIXEL[encoding]:
        return DropReason.SIZE_MISMATCH
    if data_bytes < height * step:
        return DropReason.TRUNCATED_IMAGE
    return None


@dataclass(frozen=True)
class ImageHeader:
    """What a compressed image's header says: ``kind`` "jpeg" | "png", size in px."""

    kind: str
    width: int
    height: int


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic): not DHT (C4), JPG
# (C8) or DAC (CC), which share the range.
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
# Markers without a length field (TEM, RSTn, SOI) that may stand between segments.
_JPEG_STANDALONE = {0x01, *range(0xD0, 0xD9)}


def image_header(data: bytes) -> ImageHeader | None:
    """The size a JPEG (its SOF segment) or PNG (its IHDR) declares, read without decoding;
    None when the bytes are neither or the header is cut off or malformed."""
    if data.startswith(_PNG_SIGNATURE):
        if len(data) < 24 or data[12:16] != b"IHDR":
            return None
        width, height = struct.unpack(">II", data[16:24])
        return ImageHeader("png", width, height)
    if not data.startswith(b"\xff\xd8"):
        return None
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in _JPEG_STANDALONE:
            i += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image, start of scan: no frame header before it
            return None
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if length < 2:
            return None
        if marker in _JPEG_SOF:
            if i + 9 > len(data) or length < 7:
                return None
            height, width = struct.unpack(">HH", data[i + 5 : i + 9])
            return ImageHeader("jpeg", width, height)
        i += 2 + length
    return None


def compressed_image_problem(
    image_format: str, data: bytes, pixel_budget: int = DEFAULT_PIXEL_BUDGET
) -> DropReason | None:
    """A sensor_msgs/CompressedImage that must not be decoded: empty, neither JPEG nor PNG, a
    header cut off, a ``format`` naming the other kind, a size of zero or over the budget."""
    if len(data) == 0:
        return DropReason.EMPTY_IMAGE
    head = image_header(data)
    if head is None:
        magic = data.startswith(b"\xff\xd8") or data.startswith(_PNG_SIGNATURE[:4])
        return DropReason.UNDECODABLE if magic else DropReason.UNKNOWN_ENCODING
    named = image_format.lower()
    other = "png" if head.kind == "jpeg" else "jpeg"
    if other in named and head.kind not in named.replace("jpg", "jpeg"):
        return DropReason.SIZE_MISMATCH
    if head.width == 0 or head.height == 0:
        return DropReason.EMPTY_IMAGE
    if head.width * head.height > pixel_budget:
        return DropReason.PIXEL_BUDGET
    return None


def frame_problem(frame_id: str, expected: str) -> DropReason | None:
    """``unknown_frame`` when ``frame_id`` is not ``expected`` (the frame an input must be in,
    e.g. ``map`` for every pose)."""
    return None if frame_id == expected else DropReason.UNKNOWN_FRAME


class FrameLatch:
    """The frame of each sensor stream, latched from its first message: recordings of other
    drivers name their frames otherwise (``imu_link``), but a stream switching frames mid-way
    is data in axes the graph does not know."""

    def __init__(self) -> None:
        self._frames: dict[str, str] = {}

    def problem(self, stream: str, frame_id: str) -> DropReason | None:
        first = self._frames.setdefault(stream, frame_id)
        return None if frame_id == first else DropReason.UNKNOWN_FRAME


class PublisherSequence:
    """Notices a restarted publisher by the publication sequence numbers DDS gives each message
    (rclpy's message info): a new writer starts again at 1, so a number below the stream's last
    one means its publisher is another process now — a restarted node, whose state (an
    orientation filter's heading) is not the one the consumer relied on. For a stream with one
    publisher (two publishers' numbers interleave)."""

    def __init__(self) -> None:
        self._last: dict[str, int] = {}
        self.restarts: dict[str, int] = {}

    def restarted(self, stream: str, sequence_number: int | None) -> bool:
        """True when ``sequence_number`` (None: not known) shows a new publisher of ``stream``."""
        if sequence_number is None:
            return False
        last = self._last.get(stream)
        self._last[stream] = sequence_number
        if last is None or sequence_number >= last:
            return False
        self.restarts[stream] = self.restarts.get(stream, 0) + 1
        return True


# ---- counts ---------------------------------------------------------------------------------


@dataclass
class DropCounts:
    """Dropped inputs by (input, reason), and how many were dropped since ``take_new`` last."""

    by_input: dict[tuple[str, str], int] = field(default_factory=dict)
    _reported_total: int = 0

    def add(self, stream: str, reason: DropReason | str) -> None:
        key = (stream, str(reason))
        self.by_input[key] = self.by_input.get(key, 0) + 1

    @property
    def total(self) -> int:
        return sum(self.by_input.values())

    def by_reason(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for (_, reason), n in self.by_input.items():
            out[reason] = out.get(reason, 0) + n
        return dict(sorted(out.items()))

    def take_new(self) -> int:
        """Drops since the last call (the period a diagnostic status covers)."""
        total = self.total
        new, self._reported_total = total - self._reported_total, total
        return new


# ---- stamps ---------------------------------------------------------------------------------


class StampVerdict(enum.Enum):
    """What a stamp is to its stream and its node."""

    ACCEPT = "accept"
    RESTART = "restart"  # time jumped back and the stream confirmed it: accepted, reset the node
    JUMP_FORWARD = "jump_forward"  # a forward jump the stream confirmed: accepted
    DUPLICATE = "duplicate"
    BACKWARDS = "backwards"
    FUTURE = "future"

    @property
    def accepted(self) -> bool:
        return self not in _STAMP_REASONS

    @property
    def reason(self) -> DropReason | None:
        return _STAMP_REASONS.get(self)


_STAMP_REASONS = {
    StampVerdict.DUPLICATE: DropReason.STAMP_DUPLICATE,
    StampVerdict.BACKWARDS: DropReason.STAMP_BACKWARDS,
    StampVerdict.FUTURE: DropReason.STAMP_FUTURE,
}


@dataclass(frozen=True)
class StampPolicy:
    """Tolerances, ns."""

    # A jump back by more than this, confirmed, is time starting over (a loop), not disorder.
    jump_back_ns: int = 1_000_000_000
    # Ahead of the node's data time by more than this: implausible until confirmed.
    future_ns: int = 5_000_000_000
    # Ahead of the node's clock by more than this: implausible (see the module docstring).
    clock_future_ns: int = 3_600_000_000_000


@dataclass
class _Stream:
    newest_ns: int | None = None
    candidate_ns: int | None = None


class InputStamps:
    """The stamp policy of one node over all its input streams (module docstring)."""

    def __init__(self, policy: StampPolicy | None = None) -> None:
        self.policy = policy or StampPolicy()
        self._streams: dict[str, _Stream] = {}
        self.newest_ns: int | None = None
        self.restarts = 0

    def check(self, stream: str, stamp_ns: int, clock_ns: int = 0) -> StampVerdict:
        """The verdict on ``stamp_ns`` of ``stream``, the node's clock at ``clock_ns`` (0: no
        clock yet, as ROS time before the first ``/clock``); an accepted stamp becomes the
        stream's newest."""
        pol = self.policy
        if clock_ns > 0 and stamp_ns > clock_ns + pol.clock_future_ns:
            return StampVerdict.FUTURE
        s = self._streams.setdefault(stream, _Stream())
        if s.newest_ns is not None and stamp_ns == s.newest_ns:
            return StampVerdict.DUPLICATE
        if s.newest_ns is not None and stamp_ns < s.newest_ns:
            if s.newest_ns - stamp_ns <= pol.jump_back_ns:
                return StampVerdict.BACKWARDS
            if self._confirms(s, stamp_ns):
                self._restart(stream, stamp_ns)
                return StampVerdict.RESTART
            s.candidate_ns = stamp_ns
            return StampVerdict.BACKWARDS
        if self.newest_ns is not None and stamp_ns > self.newest_ns + pol.future_ns:
            if self._confirms(s, stamp_ns):
                self._accept(s, stamp_ns)
                return StampVerdict.JUMP_FORWARD
            s.candidate_ns = stamp_ns
            return StampVerdict.FUTURE
        self._accept(s, stamp_ns)
        return StampVerdict.ACCEPT

    def _confirms(self, s: _Stream, stamp_ns: int) -> bool:
        c = s.candidate_ns
        return c is not None and c < stamp_ns <= c + self.policy.jump_back_ns

    def _accept(self, s: _Stream, stamp_ns: int) -> None:
        s.newest_ns, s.candidate_ns = stamp_ns, None
        self.newest_ns = stamp_ns if self.newest_ns is None else max(self.newest_ns, stamp_ns)

    def _restart(self, stream: str, stamp_ns: int) -> None:
        self._streams = {stream: _Stream(newest_ns=stamp_ns)}
        self.newest_ns = stamp_ns
        self.restarts += 1


# ---- the guard a node shell holds -----------------------------------------------------------


class InputGuard:
    """One node's validation state: its stamp policy, frame latches and drop counts. The shell
    calls ``accept`` with each message's content verdict and stamp; False: drop it."""

    def __init__(self, policy: StampPolicy | None = None) -> None:
        self.stamps = InputStamps(policy)
        self.frames = FrameLatch()
        self.drops = DropCounts()
        # Messages let through, by input (a test sees good input still taken after bad).
        self.accepted: dict[str, int] = {}
        # Set by a RESTART: the shell resets its state before handing the message on.
        self.restarted = False
        # The node's clock (ns; 0: not known), as of its last diagnostics period: the clock
        # check's tolerance is an hour, so a second-old reading saves a clock call per message.
        self.clock_ns = 0

    def drop(self, stream: str, reason: DropReason | None) -> bool:
        """Count ``reason`` for ``stream``; True when there is one (the message is dropped)."""
        if reason is None:
            return False
        self.drops.add(stream, reason)
        return True

    def accept(
        self,
        stream: str,
        problem: DropReason | None,
        stamp_ns: int | None = None,
        clock_ns: int | None = None,
    ) -> bool:
        """True when the message may go to the core: no content ``problem`` and, when it has a
        stamp, one the policy accepts against ``clock_ns`` (None: the guard's ``clock_ns``).
        After a jump back ``restarted`` is set (the caller resets and clears it)."""
        if self.drop(stream, problem):
            return False
        if stamp_ns is None:
            self.accepted[stream] = self.accepted.get(stream, 0) + 1
            return True
        verdict = self.stamps.check(
            stream, stamp_ns, self.clock_ns if clock_ns is None else clock_ns
        )
        if self.drop(stream, verdict.reason):
            return False
        if verdict is StampVerdict.RESTART:
            self.restarted = True
        self.accepted[stream] = self.accepted.get(stream, 0) + 1
        return True

    def take_restart(self) -> bool:
        """True once after each jump back (the caller resets its state)."""
        restarted, self.restarted = self.restarted, False
        return restarted


class DiagnosticLevel(enum.IntEnum):
    """diagnostic_msgs/DiagnosticStatus levels."""

    OK = 0
    WARN = 1
    ERROR = 2


@dataclass(frozen=True)
class NodeStatus:
    """One node's DiagnosticStatus content: level, message and key/values (all strings)."""

    level: DiagnosticLevel
    message: str
    values: tuple[tuple[str, str], ...]


DROPPED_PREFIX = "dropped."


def diagnostic_status(
    guard: InputGuard, degraded: str = "", extra: dict[str, str] | None = None
) -> NodeStatus:
    """The status of the period since the last call: WARN when something was dropped in it or
    ``degraded`` says why the node's output is degraded (e.g. no fix for N s). Keys:
    ``dropped.<reason>`` (the node's totals), ``dropped.<reason>.<input>``, ``dropped``,
    ``accepted.<input>``, ``time_jumps_back``, then ``extra``."""
    new = guard.drops.take_new()
    values: list[tuple[str, str]] = [("dropped", str(guard.drops.total))]
    values += [(f"{DROPPED_PREFIX}{r}", str(n)) for r, n in guard.drops.by_reason().items()]
    values += [
        (f"{DROPPED_PREFIX}{reason}.{stream}", str(n))
        for (stream, reason), n in sorted(guard.drops.by_input.items())
    ]
    values += [(f"accepted.{stream}", str(n)) for stream, n in sorted(guard.accepted.items())]
    values.append(("time_jumps_back", str(guard.stamps.restarts)))
    values += sorted((extra or {}).items())
    notes = []
    if new:
        notes.append(f"{new} inputs dropped in the last period")
    if degraded:
        notes.append(degraded)
    level = DiagnosticLevel.WARN if notes else DiagnosticLevel.OK
    return NodeStatus(level, "; ".join(notes) or "ok", tuple(values))


def dropped_by_reason(values: Iterable[tuple[str, str]]) -> dict[str, int]:
    """The node totals (``dropped.<reason>``) of a status's key/values."""
    out = {}
    for key, value in values:
        if key.startswith(DROPPED_PREFIX) and "." not in key[len(DROPPED_PREFIX) :]:
            out[key[len(DROPPED_PREFIX) :]] = int(value)
    return out
