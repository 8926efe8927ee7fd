"""ROS shell of the phone bridge: bridge samples → sensor_msgs on the ``/phone/*`` topics.

Only message conversion lives here; units, axes and stamps are already final in the samples
(``bridge_protocol``). Topics (docs/ARCHITECTURE.md contract): ``/phone/imu/data_raw`` (Imu, no
orientation), ``/phone/imu/mag`` (MagneticField), ``/phone/fix`` (NavSatFix),
``/phone/camera/image_raw/compressed`` (CompressedImage, jpeg) with ``/phone/camera/camera_info``
(CameraInfo, same stamp); and ``/phone/imu/orientation`` (QuaternionStamped, ``phone_imu`` in
``enu``) from the phone's own fusion, for comparison with the orientation filter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from geometry_msgs.msg import QuaternionStamped
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, CompressedImage, Imu, MagneticField, NavSatFix, NavSatStatus

from cityar_ros import topics
from cityar_tracker.bridge.bridge_protocol import (
    CameraCalibration,
    FixSample,
    ImageSample,
    ImuSample,
    MagSample,
    OrientationSample,
    Sample,
    default_calibration,
)

TOPIC_IMU = topics.IMU_RAW
TOPIC_MAG = topics.MAG
TOPIC_ORIENTATION = topics.PHONE_ORIENTATION
TOPIC_FIX = topics.FIX
TOPIC_IMAGE = topics.CAMERA_IMAGE_COMPRESSED
TOPIC_CAMERA_INFO = topics.CAMERA_INFO


def _stamp(header, stamp_ns: int, frame_id: str) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    header.frame_id = frame_id


class PhonePublisher:
    """Publishers of one bridge node; :meth:`publish` is the server's sample sink.

    Parameters (imu_tools vocabulary where it applies): ``imu_frame`` (phone_imu),
    ``camera_frame`` (camera_optical), ``world_frame`` (enu).
    """

    def __init__(self, node: Node, calibration: CameraCalibration | None = None) -> None:
        self._node = node
        self._imu_frame = node.declare_parameter("imu_frame", "phone_imu").value
        self._camera_frame = node.declare_parameter("camera_frame", "camera_optical").value
        self._world_frame = node.declare_parameter("world_frame", "enu").value
        self._calibration = calibration
        self._camera_info: dict[tuple[int, int], CameraInfo] = {}
        sensors = QoSProfile(
            depth=100, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE
        )
        images = QoSProfile(
            depth=5, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE
        )
        self._imu = node.create_publisher(Imu, TOPIC_IMU, sensors)
        self._mag = node.create_publisher(MagneticField, TOPIC_MAG, sensors)
        self._orientation = node.create_publisher(QuaternionStamped, TOPIC_ORIENTATION, sensors)
        self._fix = node.create_publisher(NavSatFix, TOPIC_FIX, sensors)
        self._image = node.create_publisher(CompressedImage, TOPIC_IMAGE, images)
        self._info = node.create_publisher(CameraInfo, TOPIC_CAMERA_INFO, images)

    def publish(self, samples: Sequence[Sample]) -> None:
        for sample in samples:
            match sample:
                case ImuSample():
                    self._publish_imu(sample)
                case MagSample():
                    self._publish_mag(sample)
                case OrientationSample():
                    self._publish_orientation(sample)
                case FixSample():
                    self._publish_fix(sample)
                case ImageSample():
                    self._publish_image(sample)

    def _publish_imu(self, sample: ImuSample) -> None:
        msg = Imu()
        _stamp(msg.header, sample.stamp_ns, self._imu_frame)
        msg.orientation_covariance[0] = -1.0  # REP-145: no orientation estimate
        a, w = msg.linear_acceleration, msg.angular_velocity
        a.x, a.y, a.z = sample.accel_mps2
        w.x, w.y, w.z = sample.gyro_radps
        self._imu.publish(msg)

    def _publish_mag(self, sample: MagSample) -> None:
        msg = MagneticField()
        _stamp(msg.header, sample.stamp_ns, self._imu_frame)
        f = msg.magnetic_field
        f.x, f.y, f.z = sample.field_t
        self._mag.publish(msg)

    def _publish_orientation(self, sample: OrientationSample) -> None:
        msg = QuaternionStamped()
        _stamp(msg.header, sample.stamp_ns, self._world_frame)
        q = msg.quaternion
        q.w, q.x, q.y, q.z = sample.q_enu_from_imu_wxyz
        self._orientation.publish(msg)

    def _publish_fix(self, sample: FixSample) -> None:
        msg = NavSatFix()
        _stamp(msg.header, sample.stamp_ns, self._imu_frame)
        msg.status.status = NavSatStatus.STATUS_FIX
        msg.status.service = NavSatStatus.SERVICE_GPS
        msg.latitude, msg.longitude, msg.altitude = (
            sample.latitude_deg,
            sample.longitude_deg,
            sample.altitude_m,
        )
        var_h = sample.horizontal_accuracy_m**2
        if math.isnan(sample.vertical_accuracy_m):
            # The browser gave no vertical accuracy: GNSS height is typically 1.5× worse.
            var_v = (1.5 * sample.horizontal_accuracy_m) ** 2
            msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_APPROXIMATED
        else:
            var_v = sample.vertical_accuracy_m**2
            msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
        msg.position_covariance = [var_h, 0.0, 0.0, 0.0, var_h, 0.0, 0.0, 0.0, var_v]
        self._fix.publish(msg)

    def _publish_image(self, sample: ImageSample) -> None:
        image = CompressedImage()
        _stamp(image.header, sample.stamp_ns, self._camera_frame)
        image.format = "jpeg"
        image.data = sample.jpeg
        info = self._info_for(sample.width_px, sample.height_px)
        info.header = image.header
        self._image.publish(image)
        self._info.publish(info)

    def _info_for(self, width_px: int, height_px: int) -> CameraInfo:
        key = (width_px, height_px)
        if key not in self._camera_info:
            if self._calibration is None:
                calibration = default_calibration(width_px, height_px)
            else:
                calibration = self._calibration.for_size(width_px, height_px)
            info = CameraInfo()
            info.width, info.height = width_px, height_px
            info.distortion_model = calibration.distortion_model
            info.d = list(calibration.d)
            info.k = list(calibration.k)
            info.r = list(calibration.r)
            info.p = list(calibration.p)
            self._camera_info[key] = info
            self._node.get_logger().info(
                f"camera {width_px}x{height_px}: "
                f"{'calibration scaled from YAML' if self._calibration else 'default intrinsics'}"
            )
        return self._camera_info[key]
