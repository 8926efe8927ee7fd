"""Writes a simulated recording as a rosbag2 MCAP bag (version 9) with rosbags.

Message types come from the project's typestore (ROS 2 Jazzy plus cityar_msgs and tf2_msgs,
registered from their .msg files), so the bag embeds the same definitions and type hashes as
rosidl. Messages are collected first and written in timestamp order; the bag's timestamps are
the messages' header stamps (ns), so a bag depends only on what was simulated, never on the
wall clock.

Topics (docs/ARCHITECTURE.md): ``/phone/camera/image_raw/compressed`` (CompressedImage, jpeg),
``/phone/camera/camera_info`` (CameraInfo, plumb_bob), ``/phone/imu/data_raw`` (Imu, no
orientation), ``/phone/imu/mag`` (MagneticField, T), ``/phone/fix`` (NavSatFix) with
``/phone/fix/satellites`` (std_msgs/UInt8, same stamp: NavSatFix has no satellite count), and
the truth: ``/ground_truth/camera_pose`` (PoseStamped, camera_optical in map),
``/ground_truth/imu_pose`` (PoseStamped, phone_imu in map, at the IMU's sample times) and
``/ground_truth/doors`` (cityar_msgs/DoorDetections, true corners, score 1).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

from cityar_ros import topics
from cityar_ros.camera_model import CameraModel
from cityar_sim.errors import SimulationError

CAMERA_FRAME = "camera_optical"
IMU_FRAME = "phone_imu"
MAP_FRAME = "map"
NS_PER_S = 1_000_000_000

TOPICS: dict[str, str] = {
    topics.CAMERA_IMAGE_COMPRESSED: "sensor_msgs/msg/CompressedImage",
    topics.CAMERA_INFO: "sensor_msgs/msg/CameraInfo",
    topics.IMU_RAW: "sensor_msgs/msg/Imu",
    topics.MAG: "sensor_msgs/msg/MagneticField",
    topics.FIX: "sensor_msgs/msg/NavSatFix",
    topics.FIX_SATELLITES: "std_msgs/msg/UInt8",
    topics.TRUTH_CAMERA_POSE: "geometry_msgs/msg/PoseStamped",
    topics.TRUTH_IMU_POSE: "geometry_msgs/msg/PoseStamped",
    topics.TRUTH_DOORS: "cityar_msgs/msg/DoorDetections",
}


def _typestore():
    from cityar_ros.bag_typestore import project_typestore

    return project_typestore()


@dataclass
class BagBuilder:
    """Collects messages (by topic, stamp) and writes them sorted into a bag directory."""

    store: Any = field(default_factory=_typestore)
    _messages: list[tuple[int, int, str, bytes]] = field(default_factory=list)

    def _t(self, name: str):
        return self.store.types[name]

    def header(self, stamp_ns: int, frame_id: str):
        """std_msgs/Header at ``stamp_ns``."""
        t = self._t("builtin_interfaces/msg/Time")(
            sec=int(stamp_ns // NS_PER_S), nanosec=int(stamp_ns % NS_PER_S)
        )
        return self._t("std_msgs/msg/Header")(stamp=t, frame_id=frame_id)

    def add(self, topic: str, stamp_ns: int, msg) -> None:
        """Queue one message for ``topic`` at ``stamp_ns``."""
        msgtype = TOPICS[topic]
        data = bytes(self.store.serialize_cdr(msg, msgtype))
        self._messages.append((int(stamp_ns), len(self._messages), topic, data))

    def _pose(self, t_map_from_x: np.ndarray, q_xyzw: np.ndarray):
        p = t_map_from_x[:3, 3]
        q = q_xyzw
        point = self._t("geometry_msgs/msg/Point")(x=float(p[0]), y=float(p[1]), z=float(p[2]))
        quat = self._t("geometry_msgs/msg/Quaternion")(
            x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
        )
        return self._t("geometry_msgs/msg/Pose")(position=point, orientation=quat)

    def add_poses(self, topic: str, stamps_ns: np.ndarray, t_map_from_x: np.ndarray) -> None:
        """PoseStamped of a frame in ``map``, one per stamp (``t_map_from_x`` N×4×4)."""
        from scipy.spatial.transform import Rotation

        t = np.asarray(t_map_from_x, np.float64).reshape(-1, 4, 4)
        q = Rotation.from_matrix(t[:, :3, :3]).as_quat()  # x, y, z, w: ROS order
        pose_t = self._t("geometry_msgs/msg/PoseStamped")
        for stamp, ti, qi in zip(stamps_ns, t, q, strict=True):
            msg = pose_t(header=self.header(int(stamp), MAP_FRAME), pose=self._pose(ti, qi))
            self.add(topic, int(stamp), msg)

    def add_image(self, stamp_ns: int, jpeg: bytes) -> None:
        """A JPEG camera frame."""
        msg = self._t("sensor_msgs/msg/CompressedImage")(
            header=self.header(stamp_ns, CAMERA_FRAME),
            format="jpeg",
            data=np.frombuffer(jpeg, np.uint8),
        )
        self.add(topics.CAMERA_IMAGE_COMPRESSED, stamp_ns, msg)

    def add_camera_info(self, stamp_ns: int, camera: CameraModel) -> None:
        """CameraInfo (plumb_bob) of ``camera``."""
        k = camera.k
        dist = np.zeros(5) if camera.dist is None else camera.dist
        p = np.zeros((3, 4))
        p[:, :3] = k
        msg = self._t("sensor_msgs/msg/CameraInfo")(
            header=self.header(stamp_ns, CAMERA_FRAME),
            height=camera.height,
            width=camera.width,
            distortion_model="plumb_bob",
            d=np.asarray(dist, np.float64),
            k=k.ravel().astype(np.float64),
            r=np.eye(3).ravel(),
            p=p.ravel(),
            binning_x=0,
            binning_y=0,
            roi=self._t("sensor_msgs/msg/RegionOfInterest")(
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
            ),
        )
        self.add(topics.CAMERA_INFO, stamp_ns, msg)

    def _vec(self, v) -> Any:
        return self._t("geometry_msgs/msg/Vector3")(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def add_imu(
        self, stamp_ns: int, accel_mps2: np.ndarray, gyro_radps: np.ndarray, accel_var, gyro_var
    ) -> None:
        """Raw Imu (REP-145: orientation unknown, covariance[0] = −1)."""
        orientation_cov = np.zeros(9)
        orientation_cov[0] = -1.0
        msg = self._t("sensor_msgs/msg/Imu")(
            header=self.header(stamp_ns, IMU_FRAME),
            orientation=self._t("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=orientation_cov,
            angular_velocity=self._vec(gyro_radps),
            angular_velocity_covariance=np.diag([gyro_var] * 3).ravel(),
            linear_acceleration=self._vec(accel_mps2),
            linear_acceleration_covariance=np.diag([accel_var] * 3).ravel(),
        )
        self.add(topics.IMU_RAW, stamp_ns, msg)

    def add_mag(self, stamp_ns: int, field_t: np.ndarray, var_t2: float) -> None:
        """MagneticField in Tesla."""
        msg = self._t("sensor_msgs/msg/MagneticField")(
            header=self.header(stamp_ns, IMU_FRAME),
            magnetic_field=self._vec(field_t),
            magnetic_field_covariance=np.diag([var_t2] * 3).ravel(),
        )
        self.add(topics.MAG, stamp_ns, msg)

    def add_fix(
        self, stamp_ns: int, lat: float, lon: float, alt: float, std_m: float, satellites: int
    ) -> None:
        """NavSatFix plus the satellite count beside it."""
        status_t = self._t("sensor_msgs/msg/NavSatStatus")
        status = status_t(
            status=status_t.STATUS_FIX if satellites >= 4 else status_t.STATUS_NO_FIX,
            service=status_t.SERVICE_GPS,
        )
        fix_t = self._t("sensor_msgs/msg/NavSatFix")
        msg = fix_t(
            header=self.header(stamp_ns, IMU_FRAME),
            status=status,
            latitude=float(lat),
            longitude=float(lon),
            altitude=float(alt),
            position_covariance=np.diag([std_m**2, std_m**2, (1.6 * std_m) ** 2]).ravel(),
            position_covariance_type=fix_t.COVARIANCE_TYPE_APPROXIMATED,
        )
        self.add(topics.FIX, stamp_ns, msg)
        self.add(topics.FIX_SATELLITES, stamp_ns, self._t("std_msgs/msg/UInt8")(data=satellites))

    def add_doors(self, stamp_ns: int, doors: list[tuple[str, np.ndarray]]) -> None:
        """The true doors of one frame: (gml_id, 4×2 px corners TL, TR, BR, BL)."""
        point = self._t("geometry_msgs/msg/Point32")
        det = self._t("cityar_msgs/msg/DoorDetection")
        items = [
            det(
                corners_px=[point(x=float(u), y=float(v), z=0.0) for u, v in corners],
                score=1.0,
                door_id=gml_id,
            )
            for gml_id, corners in doors
        ]
        msg = self._t("cityar_msgs/msg/DoorDetections")(
            header=self.header(stamp_ns, CAMERA_FRAME), doors=items, detect_ms=0.0
        )
        self.add(topics.TRUTH_DOORS, stamp_ns, msg)

    def counts(self) -> dict[str, int]:
        """Messages queued per topic."""
        out: dict[str, int] = {}
        for _, _, topic, _ in self._messages:
            out[topic] = out.get(topic, 0) + 1
        return out

    def write(self, out_dir: Path) -> None:
        """Write the bag directory (metadata.yaml + one .mcap); ``out_dir`` must not exist."""
        out_dir = Path(out_dir)
        if out_dir.exists():
            raise SimulationError(f"{out_dir} exists; choose a new --out path or remove it")
        if not out_dir.parent.is_dir():
            raise SimulationError(f"the folder {out_dir.parent} does not exist")
        self._messages.sort(key=lambda m: (m[0], m[1]))
        with Writer(out_dir, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            used = sorted({m[2] for m in self._messages}, key=list(TOPICS).index)
            conns = {
                topic: writer.add_connection(topic, TOPICS[topic], typestore=self.store)
                for topic in used
            }
            for stamp, _, topic, data in self._messages:
                writer.write(conns[topic], stamp, data)
