"""The validation layer on plain data: each kind of bad input gets its reason, good input none;
the pixel budget from JPEG/PNG headers (real OpenCV encodings) before any decode; the stamp
policy's backwards, duplicate, future and confirmed jumps; the counts and the status."""

from __future__ import annotations

import math
import struct
import zlib

import cv2
import numpy as np
import pytest

from cityar_ros.input_validation import (
    DiagnosticLevel,
    DropReason,
    FrameLatch,
    InputGuard,
    InputStamps,
    PublisherSequence,
    StampVerdict,
    camera_info_problem,
    compressed_image_problem,
    covariance_problem,
    diagnostic_status,
    dropped_by_reason,
    fix_problem,
    image_header,
    pose_problem,
    quaternion_problem,
    raw_image_problem,
)

S = 1_000_000_000
T0 = 1_700_000_000 * S


def _jpeg(width: int = 64, height: int = 48) -> bytes:
    ok, buf = cv2.imencode(".jpg", np.full((height, width, 3), 128, np.uint8))
    assert ok
    return buf.tobytes()


def _png(width: int = 64, height: int = 48) -> bytes:
    ok, buf = cv2.imencode(".png", np.full((height, width, 3), 128, np.uint8))
    assert ok
    return buf.tobytes()


def _with_jpeg_size(jpeg: bytes, width: int, height: int) -> bytes:
    """The JPEG with its SOF0 segment claiming ``width`` × ``height`` (a decompression bomb)."""
    i = jpeg.index(b"\xff\xc0")
    return jpeg[: i + 5] + struct.pack(">HH", height, width) + jpeg[i + 9 :]


def _png_bomb(width: int, height: int) -> bytes:
    """A PNG with a valid IHDR claiming ``width`` × ``height`` and a tiny compressed body."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    body = zlib.compress(b"\x00" * 1000)
    return (
        b"\x89PNG\r\n\x1a\n"
        + struct.pack(">I", len(ihdr))
        + chunk
        + struct.pack(">I", zlib.crc32(chunk))
        + struct.pack(">I", len(body))
        + b"IDAT"
        + body
    )


def test_image_header_reads_the_size_of_real_encodings() -> None:
    head = image_header(_jpeg(64, 48))
    assert head is not None and (head.kind, head.width, head.height) == ("jpeg", 64, 48)
    head = image_header(_png(33, 17))
    assert head is not None and (head.kind, head.width, head.height) == ("png", 33, 17)
    assert image_header(b"GIF89a") is None
    assert image_header(_jpeg()[:10]) is None


def test_compressed_images() -> None:
    assert compressed_image_problem("jpeg", _jpeg()) is None
    assert compressed_image_problem("png", _png()) is None
    assert compressed_image_problem("rgb8; jpeg compressed bgr8", _jpeg()) is None
    assert compressed_image_problem("jpeg", b"") is DropReason.EMPTY_IMAGE
    assert compressed_image_problem("jpeg", _jpeg()[:12]) is DropReason.UNDECODABLE
    assert compressed_image_problem("jpeg", b"not an image") is DropReason.UNKNOWN_ENCODING
    assert compressed_image_problem("png", _jpeg()) is DropReason.SIZE_MISMATCH
    bomb = _with_jpeg_size(_jpeg(), 60000, 60000)
    assert compressed_image_problem("jpeg", bomb) is DropReason.PIXEL_BUDGET
    assert compressed_image_problem("png", _png_bomb(100_000, 100_000)) is DropReason.PIXEL_BUDGET
    assert compressed_image_problem("jpeg", _with_jpeg_size(_jpeg(), 0, 48)) is (
        DropReason.EMPTY_IMAGE
    )
    # Within the budget the decoder takes it; the budget is the caller's.
    assert compressed_image_problem("jpeg", _jpeg(64, 48), pixel_budget=64 * 48 - 1) is (
        DropReason.PIXEL_BUDGET
    )


def test_raw_images() -> None:
    assert raw_image_problem("rgb8", 4, 2, 12, 24) is None
    assert raw_image_problem("yuv422", 4, 2, 8, 16) is DropReason.UNKNOWN_ENCODING
    assert raw_image_problem("rgb8", 0, 2, 12, 24) is DropReason.EMPTY_IMAGE
    assert raw_image_problem("rgb8", 4, 2, 12, 0) is DropReason.EMPTY_IMAGE
    assert raw_image_problem("rgb8", 4, 2, 8, 24) is DropReason.SIZE_MISMATCH
    assert raw_image_problem("rgb8", 4, 2, 12, 20) is DropReason.TRUNCATED_IMAGE
    assert raw_image_problem("mono8", 10**5, 10**5, 10**5, 10**10) is DropReason.PIXEL_BUDGET


def test_camera_info() -> None:
    k = [500.0, 0, 320, 0, 500, 240, 0, 0, 1]
    assert camera_info_problem(k, 640, 480, [0.1, 0, 0, 0, 0]) is None
    assert camera_info_problem([0.0] * 9, 640, 480, []) is DropReason.BAD_CAMERA_MATRIX
    assert camera_info_problem([math.nan, *k[1:]], 640, 480, []) is DropReason.BAD_CAMERA_MATRIX
    assert camera_info_problem(k, 0, 480, []) is DropReason.BAD_CAMERA_MATRIX
    assert camera_info_problem(k, 640, 480, [math.inf]) is DropReason.BAD_CAMERA_MATRIX


def test_poses_quaternions_covariances_fixes() -> None:
    eye = np.eye(6).ravel()
    assert pose_problem([1, 2, 3], [0, 0, 0, 1], eye) is None
    assert pose_problem([math.nan, 2, 3], [0, 0, 0, 1], eye) is DropReason.NON_FINITE
    assert pose_problem([1, 2, 3], [0, 0, 0, 0], eye) is DropReason.NOT_A_ROTATION
    assert pose_problem([1, 2, 3], [0, 0, 0, 1], -eye) is DropReason.BAD_COVARIANCE
    assert quaternion_problem([math.inf, 0, 0, 0]) is DropReason.NON_FINITE
    assert covariance_problem([1.0] * 8, 3) is DropReason.BAD_COVARIANCE
    assert fix_problem(48.1, 11.5) is None
    assert fix_problem(math.nan, 11.5) is DropReason.NON_FINITE
    assert fix_problem(91.0, 11.5) is DropReason.OUT_OF_RANGE


def test_frame_latch_takes_the_first_frame_of_each_stream() -> None:
    latch = FrameLatch()
    assert latch.problem("imu", "imu_link") is None
    assert latch.problem("imu", "imu_link") is None
    assert latch.problem("imu", "camera_optical") is DropReason.UNKNOWN_FRAME
    assert latch.problem("mag", "phone_imu") is None


def test_stamps_backwards_duplicate_and_future_are_dropped() -> None:
    stamps = InputStamps()
    assert stamps.check("imu", T0) is StampVerdict.ACCEPT
    assert stamps.check("imu", T0) is StampVerdict.DUPLICATE
    assert stamps.check("imu", T0 - S // 2) is StampVerdict.BACKWARDS
    # A future stamp is dropped and never becomes the node's now: the next sample goes on.
    assert stamps.check("imu", T0 + 3600 * S) is StampVerdict.FUTURE
    assert stamps.newest_ns == T0
    assert stamps.check("imu", T0 + S // 100) is StampVerdict.ACCEPT
    # Ahead of the node's clock by more than the tolerance: always dropped.
    assert stamps.check("cam", T0 + 2 * S, clock_ns=T0 - 7200 * S) is StampVerdict.FUTURE
    # Another stream far ahead of the node's data time.
    assert stamps.check("cam", T0 + 60 * S) is StampVerdict.FUTURE
    assert stamps.check("cam", T0 + S // 10) is StampVerdict.ACCEPT


def test_a_confirmed_jump_back_restarts_every_stream_a_lone_one_does_not() -> None:
    stamps = InputStamps()
    for i in range(100):
        assert stamps.check("imu", T0 + i * S // 10).accepted
        assert stamps.check("cam", T0 + i * S // 10 + 1).accepted
    # One corrupt stamp far back: dropped, the stream goes on.
    assert stamps.check("imu", 5) is StampVerdict.BACKWARDS
    assert stamps.check("imu", T0 + 100 * S // 10) is StampVerdict.ACCEPT
    assert stamps.restarts == 0
    # The bag starts over: the first stamp is the candidate, the second confirms.
    assert stamps.check("imu", T0) is StampVerdict.BACKWARDS
    assert stamps.check("imu", T0 + S // 10) is StampVerdict.RESTART
    assert stamps.restarts == 1 and stamps.newest_ns == T0 + S // 10
    # The other stream starts afresh too: its first stamp of the new pass is taken at once.
    assert stamps.check("cam", T0 + 1) is StampVerdict.ACCEPT


def test_a_confirmed_jump_forward_is_taken() -> None:
    stamps = InputStamps()
    assert stamps.check("imu", T0).accepted
    assert stamps.check("imu", T0 + 600 * S) is StampVerdict.FUTURE
    assert stamps.check("imu", T0 + 600 * S + S // 100) is StampVerdict.JUMP_FORWARD
    assert stamps.newest_ns == T0 + 600 * S + S // 100


def test_guard_counts_by_input_and_reason_and_the_status_warns_per_period() -> None:
    guard = InputGuard()
    assert guard.accept("/a", None, T0)
    assert not guard.accept("/a", DropReason.NON_FINITE, T0 + 1)
    assert not guard.accept("/a", None, T0)
    assert not guard.accept("/b", DropReason.NON_FINITE)
    status = diagnostic_status(guard)
    assert status.level is DiagnosticLevel.WARN and "3 inputs dropped" in status.message
    values = dict(status.values)
    assert values["dropped"] == "3"
    assert values["dropped.non_finite./a"] == "1" and values["dropped.non_finite./b"] == "1"
    assert values["accepted./a"] == "1" and "accepted./b" not in values
    assert dropped_by_reason(status.values) == {"non_finite": 2, "stamp_duplicate": 1}
    # Nothing new in the next period: OK, the totals stay.
    quiet = diagnostic_status(guard)
    assert quiet.level is DiagnosticLevel.OK and dict(quiet.values)["dropped"] == "3"
    degraded = diagnostic_status(guard, degraded="no fix for 12.0 s")
    assert degraded.level is DiagnosticLevel.WARN and "no fix" in degraded.message


def test_guard_reports_a_restart_once() -> None:
    guard = InputGuard()
    for i in range(20):
        assert guard.accept("/imu", None, T0 + i * S // 2)
    assert not guard.accept("/imu", None, T0)
    assert not guard.take_restart()
    assert guard.accept("/imu", None, T0 + S // 10)
    assert guard.take_restart() and not guard.take_restart()
    assert dict(diagnostic_status(guard).values)["time_jumps_back"] == "1"


@pytest.mark.parametrize("reason", list(DropReason))
def test_every_reason_is_a_plain_name(reason: DropReason) -> None:
    assert str(reason).isidentifier() and "." not in str(reason)


def test_a_publisher_starting_its_numbers_over_is_a_restart() -> None:
    seq = PublisherSequence()
    assert not any(seq.restarted("/imu", n) for n in (1, 2, 3, 5, 9))
    assert not seq.restarted("/imu", None)
    assert seq.restarted("/imu", 1)
    assert not seq.restarted("/imu", 2)
    assert not seq.restarted("/other", 1)
    assert seq.restarts == {"/imu": 1}
