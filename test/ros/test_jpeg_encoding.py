"""The JPEG encoder of published frames on real OpenCV: a frame comes back through the module's
own decoder close to what went in, in RGB order; what is no RGB frame is refused."""

from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import CompressedImage

from cityar_ros.errors import RosError
from cityar_ros.image_messages import image_from_compressed, jpeg_from_rgb


def test_a_frame_round_trips_in_rgb_order() -> None:
    frame = np.zeros((48, 64, 3), np.uint8)
    frame[:, :32] = (220, 30, 30)  # red left half
    frame[:, 32:] = (30, 30, 220)  # blue right half
    msg = CompressedImage(format="jpeg", data=jpeg_from_rgb(frame, 90))
    back = image_from_compressed(msg, "rgb")
    assert back.shape == frame.shape
    assert np.abs(back.astype(int) - frame.astype(int)).mean() < 3.0
    assert back[24, 8, 0] > 200 and back[24, 56, 2] > 200


@pytest.mark.parametrize(
    ("frame", "quality", "match"),
    [
        (np.zeros((4, 4), np.uint8), 80, "no RGB uint8 frame"),
        (np.zeros((4, 4, 3), np.float32), 80, "no RGB uint8 frame"),
        (np.zeros((4, 4, 3), np.uint8), 0, "quality must be 1..100"),
    ],
)
def test_what_is_no_frame_is_refused(frame: np.ndarray, quality: int, match: str) -> None:
    with pytest.raises(RosError, match=match):
        jpeg_from_rgb(frame, quality)
