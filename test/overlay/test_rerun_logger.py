"""The rerun logger writes an .rrd that reads back with what was logged."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cityar_render.errors import RenderError
from cityar_render.rerun_logger import (
    ENTITY_AUGMENTED,
    ENTITY_CAMERA,
    ENTITY_DOORS,
    ENTITY_IMAGE,
    ENTITY_MODEL,
    RerunLogger,
    rrd_row_counts,
    rrd_scalars,
)

K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])


def test_rrd_reads_back_with_the_logged_frames(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    rrd = tmp_path / "session" / "s.rrd"
    n_frames = 7
    with RerunLogger(rrd_path=rrd) as logger:
        n_tri = logger.log_model(
            [(rng.random((30, 3)), (1, 0, 0, 0.5)), (rng.random((6, 3)), (0, 1, 0, 1))]
        )
        assert n_tri == 12
        for i in range(n_frames):
            stamp = 1_560_000_000_000_000_000 + i * 33_333_333
            image = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
            logger.log_camera(stamp, i, np.eye(4), K, 64, 48)
            logger.log_camera_image(stamp, i, image)
            if i % 2 == 0:
                logger.log_augmented_image(stamp, i, image)
            logger.log_doors(stamp, i, [np.array([[1, 1], [9, 1], [9, 20], [1, 20]])], ["door"])
            logger.log_pose(stamp, np.array([1.0, 2.0, 3.0]))
            logger.log_sigma(stamp, "absolute", 0.2)
            logger.log_latency(stamp, "augment", 10.0 + i)
    counts = rrd_row_counts(rrd)
    assert counts["/" + ENTITY_AUGMENTED] == 4
    assert counts["/" + ENTITY_IMAGE] == n_frames
    assert counts["/" + ENTITY_CAMERA] == n_frames
    assert counts["/" + ENTITY_DOORS] == n_frames
    assert counts["/" + ENTITY_MODEL] == 1
    assert counts["/pose/position/x"] == n_frames
    assert counts["/pose/sigma_m/absolute"] == n_frames
    assert counts["/latency/augment_ms"] == n_frames
    stamps, latencies = rrd_scalars(rrd, "/latency/augment_ms")
    np.testing.assert_array_equal(latencies, 10.0 + np.arange(n_frames))
    assert stamps[0] == 1_560_000_000_000_000_000 and np.all(np.diff(stamps) == 33_333_333)
    assert rrd_scalars(rrd, "/latency/nothing")[1].size == 0


def test_jpeg_bytes_are_logged_as_they_are(tmp_path: Path) -> None:
    import cv2

    ok, jpeg = cv2.imencode(".jpg", np.full((32, 32, 3), 90, np.uint8))
    assert ok
    rrd = tmp_path / "j.rrd"
    with RerunLogger(rrd_path=rrd) as logger:
        logger.log_camera_image(1, 0, jpeg.tobytes())
    assert rrd_row_counts(rrd)["/" + ENTITY_IMAGE] == 1


def test_unreadable_recording_is_a_render_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not a recording")
    with pytest.raises(RenderError, match=r"bad\.rrd"):
        rrd_row_counts(bad)


def test_rgb_frames_are_logged_as_rgb_jpeg(tmp_path: Path) -> None:
    import cv2
    from rerun.chunk import RrdReader

    red = np.zeros((16, 16, 3), np.uint8)
    red[..., 0] = 220
    rrd = tmp_path / "red.rrd"
    with RerunLogger(rrd_path=rrd) as logger:
        logger.log_augmented_image(1, 0, red)
    (blob,) = [
        bytes(c.to_record_batch().column("EncodedImage:blob").to_pylist()[0][0])
        for c in RrdReader(str(rrd)).stream()
        if c.entity_path == "/" + ENTITY_AUGMENTED
    ]
    decoded_bgr = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_COLOR)
    np.testing.assert_allclose(decoded_bgr[8, 8], [0, 0, 220], atol=4)
