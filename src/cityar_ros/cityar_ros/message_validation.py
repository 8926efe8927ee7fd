"""The validation layer's checks on whole messages (duck-typed: rclpy's and rosbags' alike): each
takes the fields it needs out of a message and asks ``input_validation``; None when the message
may go on, else the reason it is dropped. Every node and the pose service use these, so one kind
of message is checked the same way everywhere."""

from __future__ import annotations

from typing import Any

from cityar_ros.input_validation import (
    DropReason,
    camera_info_problem,
    compressed_image_problem,
    frame_problem,
    image_header,
    pose_problem,
    raw_image_problem,
)

# A camera message's kind, as the nodes queue frames: its CompressedImage or its raw Image.
COMPRESSED = "compressed"
RAW = "raw"


def image_problem(kind: str, msg: Any, size: tuple[int, int] | None = None) -> DropReason | None:
    """Why a camera message (``kind`` COMPRESSED or RAW) must not be decoded, read from its
    fields and header only (a compressed image's pixel budget before decoding); a size other
    than ``size`` (width, height px: the calibration's) is ``size_mismatch``."""
    if kind == COMPRESSED:
        data = bytes(msg.data)
        problem = compressed_image_problem(msg.format, data)
        head = image_header(data) if problem is None else None
        found = None if head is None else (head.width, head.height)
    else:
        problem = raw_image_problem(msg.encoding, msg.width, msg.height, msg.step, len(msg.data))
        found = (int(msg.width), int(msg.height))
    if problem is None and size is not None and found != size:
        return DropReason.SIZE_MISMATCH
    return problem


def info_problem(msg: Any) -> DropReason | None:
    """Why a sensor_msgs/CameraInfo is no calibration (NaN or zero K, size zero)."""
    return camera_info_problem(msg.k, int(msg.width), int(msg.height), msg.d)


def pose_message_problem(msg: Any, fixed_frame: str) -> DropReason | None:
    """Why a PoseStamped or PoseWithCovarianceStamped is no pose in ``fixed_frame``: non-finite,
    no rotation, no covariance, another frame."""
    with_covariance = hasattr(msg.pose, "covariance")
    pose = msg.pose.pose if with_covariance else msg.pose
    p, o = pose.position, pose.orientation
    return pose_problem(
        [p.x, p.y, p.z],
        [o.x, o.y, o.z, o.w],
        msg.pose.covariance if with_covariance else None,
    ) or frame_problem(msg.header.frame_id, fixed_frame)
