"""Every kind of bad input, sent to each node through DDS: the node stays alive, counts the drop by
input and reason on `/diagnostics` (WARN in the period it happened), and still answers good input
after it — the orientation, position and fusion nodes with their output, the absolute pose node
with a door fix by its service (whose bad requests are refused and counted too), the render node
with its frames taken."""

from __future__ import annotations

import math
import struct
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cityar_testing.node_process import start_node, stop_node
from cityar_testing.sensor_data import AACHEN_LAT_DEG, AACHEN_LON_DEG, CRS, DAY

pytestmark = pytest.mark.graph

S = 1_000_000_000
# Stamps of 2023: in the past of every node's clock, as a recording's are.
T0_NS = 1_700_000_000 * S
FUTURE_NS = 3600 * S
BAG = Path(__file__).resolve().parents[2] / "bags" / "door_approach_lod4"


def _stamp(msg: Any, stamp_ns: int, frame_id: str) -> Any:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, S)
    msg.header.frame_id = frame_id
    return msg


def _raw_imu(stamp_ns: int, frame_id: str = "phone_imu", gyro_x: float = 0.0) -> Any:
    from sensor_msgs.msg import Imu

    msg = _stamp(Imu(), stamp_ns, frame_id)
    msg.orientation_covariance[0] = -1.0
    msg.angular_velocity.x = gyro_x
    msg.linear_acceleration.z = 9.81
    return msg


def _oriented_imu(stamp_ns: int, q_xyzw=(0.0, 0.0, 0.0, 1.0), frame_id: str = "phone_imu"):
    from sensor_msgs.msg import Imu

    msg = _stamp(Imu(), stamp_ns, frame_id)
    o = msg.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in q_xyzw)
    msg.orientation_covariance = (np.eye(3) * 1e-4).ravel().tolist()
    msg.linear_acceleration.z = 9.81
    return msg


def _pose_cov(stamp_ns: int, position=(1.0, 2.0, 1.5), q_xyzw=(0.0, 0.0, 0.0, 1.0), cov=None,
              frame_id: str = "map") -> Any:  # fmt: skip
    from geometry_msgs.msg import PoseWithCovarianceStamped

    msg = _stamp(PoseWithCovarianceStamped(), stamp_ns, frame_id)
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z = (float(v) for v in position)
    o.x, o.y, o.z, o.w = (float(v) for v in q_xyzw)
    msg.pose.covariance = (np.eye(6) * 1e-4 if cov is None else cov).ravel().tolist()
    return msg


def _jpeg_bomb() -> bytes:
    """A real JPEG whose frame header claims 60000 × 60000 px."""
    import cv2

    ok, buf = cv2.imencode(".jpg", np.full((48, 64, 3), 100, np.uint8))
    assert ok
    data = buf.tobytes()
    i = data.index(b"\xff\xc0")
    return data[: i + 5] + struct.pack(">HH", 60000, 60000) + data[i + 9 :]


def _compressed(stamp_ns: int, data: bytes, fmt: str = "jpeg") -> Any:
    from sensor_msgs.msg import CompressedImage

    msg = _stamp(CompressedImage(), stamp_ns, "camera_optical")
    msg.format = fmt
    msg.data = data
    return msg


def _raw_image(stamp_ns: int, width: int, height: int, step: int, data_bytes: int) -> Any:
    from sensor_msgs.msg import Image

    msg = _stamp(Image(), stamp_ns, "camera_optical")
    msg.width, msg.height, msg.step, msg.encoding = width, height, step, "rgb8"
    msg.data = bytes(data_bytes)
    return msg


def png_bytes(image: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", image)
    assert ok
    return buf.tobytes()


def _camera_info(stamp_ns: int, k: list[float], width: int = 640, height: int = 480) -> Any:
    from sensor_msgs.msg import CameraInfo

    msg = _stamp(CameraInfo(), stamp_ns, "camera_optical")
    msg.width, msg.height, msg.k, msg.distortion_model = width, height, k, "plumb_bob"
    msg.d = [0.0] * 5
    return msg


ORIENTATION_ARGS = [
    "-p", "use_mag:=false", "-p", f"latitude:={AACHEN_LAT_DEG}",
    "-p", f"longitude:={AACHEN_LON_DEG}", "-p", f"crs:={CRS}",
    "-p", f"date:={DAY.isoformat()}", "-p", "rate:=200.0",
]  # fmt: skip
POSITION_ARGS = [
    "-p", f"crs:={CRS}", "-p", "origin:=[294000.0, 5628000.0, 180.0]",
    "-p", "skip_first_fixes:=0", "-p", "average_fixes:=1",
]  # fmt: skip
K_GOOD = [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]


class Graph:
    """A node process and an in-test ROS node: publishers by topic, `/diagnostics` and the
    node's outputs listened to."""

    def __init__(self, listener: Any, proc: subprocess.Popen, name: str) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.listener = listener
        self.proc = proc
        self.name = name
        self._qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self._pubs: dict[str, Any] = {}

    def publisher(self, topic: str, cls: type) -> Any:
        if topic not in self._pubs:
            pub = self.listener.node.create_publisher(cls, topic, self._qos)
            assert self.listener.wait_for(lambda: pub.get_subscription_count() > 0, 30.0), (
                f"{self.name} never subscribed {topic}\n{stop_node(self.proc)}"
            )
            self._pubs[topic] = pub
        return self._pubs[topic]

    def send(self, topic: str, msg: Any, pause_s: float = 0.01) -> None:
        self.publisher(topic, type(msg)).publish(msg)
        time.sleep(pause_s)

    def status(self) -> tuple[int, dict[str, str]] | None:
        """The node's latest DiagnosticStatus: (level, values)."""
        for msg in reversed(self.listener.messages["/diagnostics"]):
            for s in msg.status:
                if s.name == self.name:
                    return s.level[0] if isinstance(s.level, bytes) else s.level, {
                        kv.key: kv.value for kv in s.values
                    }
        return None

    def expect_drops(self, expected: dict[str, list[str]], timeout_s: float = 15.0) -> None:
        """Wait until `/diagnostics` counts each reason of each input (topic → reasons)."""
        keys = [f"dropped.{r}.{topic}" for topic, reasons in expected.items() for r in reasons]

        def counted() -> bool:
            got = self.status()
            return got is not None and all(int(got[1].get(k, "0")) >= 1 for k in keys)

        ok = self.listener.wait_for(counted, timeout_s)
        got = self.status()
        missing = [k for k in keys if got is None or k not in got[1]]
        assert ok, f"{self.name}: not counted {missing}; status {got}\n{stop_node(self.proc)}"
        assert self.proc.poll() is None, stop_node(self.proc)

    def accepted(self, topic: str) -> int:
        got = self.status()
        return 0 if got is None else int(got[1].get(f"accepted.{topic}", "0"))

    def wait(self, predicate: Callable[[], bool], what: str, timeout_s: float = 20.0) -> None:
        assert self.listener.wait_for(predicate, timeout_s), f"{what}\n{stop_node(self.proc)}"


def _run(ros_env: dict[str, str], module: str, name: str, args: list[str],
         outputs: dict[str, type], body: Callable[[Graph], None]) -> None:  # fmt: skip
    from diagnostic_msgs.msg import DiagnosticArray

    from cityar_testing.ros_listener import Listener

    proc = start_node(module, ros_env, "--ros-args", *args)
    try:
        with Listener(ros_env, {"/diagnostics": DiagnosticArray, **outputs}) as listener:
            graph = Graph(listener, proc, name)
            graph.wait(lambda: graph.status() is not None, f"{name}: no /diagnostics", 30.0)
            body(graph)
            level_seen = [
                s.level
                for m in listener.messages["/diagnostics"]
                for s in m.status
                if s.name == name
            ]
            assert b"\x01" in level_seen or 1 in level_seen  # WARN in a period with drops
    finally:
        stop_node(proc)


def _stamps_of(msgs: list) -> list[int]:
    return [m.header.stamp.sec * S + m.header.stamp.nanosec for m in msgs]


def test_orientation_node(ros_env: dict[str, str]) -> None:
    from sensor_msgs.msg import Imu, MagneticField

    imu_in, mag_in, out = "/phone/imu/data_raw", "/phone/imu/mag", "/cityar/imu/data"

    def body(g: Graph) -> None:
        stamp = T0_NS
        for _ in range(100):
            g.send(imu_in, _raw_imu(stamp), 0.005)
            stamp += 5_000_000
        g.wait(lambda: g.listener.count(out) > 0, "no orientation out")
        last = stamp - 5_000_000
        g.send(imu_in, _raw_imu(stamp, gyro_x=math.nan))
        g.send(imu_in, _raw_imu(last))
        g.send(imu_in, _raw_imu(last - S // 2))
        g.send(imu_in, _raw_imu(last + FUTURE_NS))
        g.send(imu_in, _raw_imu(stamp + 1, frame_id="camera_optical"))
        mag = _stamp(MagneticField(), stamp, "phone_imu")
        mag.magnetic_field.x = math.inf
        g.send(mag_in, mag)
        g.expect_drops(
            {
                imu_in: [
                    "non_finite",
                    "stamp_duplicate",
                    "stamp_backwards",
                    "stamp_future",
                    "unknown_frame",
                ],
                mag_in: ["non_finite"],
            }
        )
        after = stamp + 10_000_000
        for k in range(50):
            g.send(imu_in, _raw_imu(after + k * 5_000_000), 0.005)
        g.wait(
            lambda: max(_stamps_of(g.listener.messages[out])) >= after,
            "no orientation for good samples after the bad ones",
        )
        assert max(_stamps_of(g.listener.messages[out])) < last + FUTURE_NS

    _run(
        ros_env,
        "cityar_tracker.orientation.orientation_node",
        "orientation",
        ORIENTATION_ARGS,
        {out: Imu},
        body,
    )


def test_position_node(ros_env: dict[str, str]) -> None:
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import NavSatFix, NavSatStatus

    fix_in, imu_in, out = "/phone/fix", "/cityar/imu/data", "/cityar/position"

    def fix(stamp_ns: int, lat: float, lon: float) -> Any:
        msg = _stamp(NavSatFix(), stamp_ns, "phone_imu")
        msg.latitude, msg.longitude, msg.altitude = lat, lon, 200.0
        msg.status.status = NavSatStatus.STATUS_FIX
        msg.position_covariance = [4.0, 0, 0, 0, 4.0, 0, 0, 0, 9.0]
        msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
        return msg

    def body(g: Graph) -> None:
        stamp = T0_NS
        for _ in range(5):
            g.send(imu_in, _oriented_imu(stamp))
            g.send(fix_in, fix(stamp, AACHEN_LAT_DEG, AACHEN_LON_DEG), 0.2)
            stamp += S // 5
        g.wait(lambda: g.listener.count(out) > 0, "no position out")
        g.send(fix_in, fix(stamp, math.nan, AACHEN_LON_DEG))
        g.send(fix_in, fix(stamp, 95.0, AACHEN_LON_DEG))
        g.send(fix_in, fix(stamp + FUTURE_NS, AACHEN_LAT_DEG, AACHEN_LON_DEG))
        g.send(imu_in, _oriented_imu(stamp, q_xyzw=(0.0, 0.0, 0.0, 0.0)))
        bad_cov = _oriented_imu(stamp + 1)
        bad_cov.orientation_covariance[0] = math.nan
        g.send(imu_in, bad_cov)
        g.expect_drops(
            {
                fix_in: ["non_finite", "out_of_range", "stamp_future"],
                imu_in: ["not_a_rotation", "bad_covariance"],
            }
        )
        before = g.listener.count(out)
        for _ in range(3):
            stamp += S // 5
            g.send(imu_in, _oriented_imu(stamp))
            g.send(fix_in, fix(stamp, AACHEN_LAT_DEG, AACHEN_LON_DEG), 0.2)
        g.wait(lambda: g.listener.count(out) > before, "no position for good fixes after bad")

    _run(
        ros_env,
        "cityar_tracker.position.position_node",
        "position",
        POSITION_ARGS,
        {out: PoseWithCovarianceStamped},
        body,
    )


def test_fusion_node(ros_env: dict[str, str]) -> None:
    from geometry_msgs.msg import PoseStamped

    imu_in, anchor_in, out = "/cityar/imu/data", "/cityar/absolute_pose", "/cityar/camera_pose"
    position_in = "/cityar/position"

    def body(g: Graph) -> None:
        stamp = T0_NS
        while not g.listener.count(out) and stamp < T0_NS + 20 * S:
            for _ in range(20):
                g.send(imu_in, _oriented_imu(stamp), 0.002)
                stamp += 5_000_000
            g.send(anchor_in, _pose_cov(stamp - 50_000_000), 0.05)
        g.wait(lambda: g.listener.count(out) > 0, "no fused pose")
        last = stamp - 5_000_000
        g.send(imu_in, _oriented_imu(stamp, q_xyzw=(0.0, 0.0, 0.0, 0.0)))
        g.send(imu_in, _oriented_imu(stamp, q_xyzw=(math.nan, 0.0, 0.0, 1.0)))
        g.send(imu_in, _oriented_imu(last))
        g.send(imu_in, _oriented_imu(last - S // 2))
        g.send(imu_in, _oriented_imu(last + FUTURE_NS))
        g.send(imu_in, _oriented_imu(stamp + 1, frame_id="camera_optical"))
        g.send(anchor_in, _pose_cov(last, position=(math.nan, 0.0, 0.0)))
        g.send(anchor_in, _pose_cov(last, q_xyzw=(0.0, 0.0, 0.0, 0.0)))
        g.send(anchor_in, _pose_cov(last, cov=-np.eye(6)))
        g.send(anchor_in, _pose_cov(last, frame_id="odom"))
        g.send(position_in, _pose_cov(last, position=(math.inf, 0.0, 0.0)))
        g.expect_drops(
            {
                imu_in: [
                    "not_a_rotation",
                    "non_finite",
                    "stamp_duplicate",
                    "stamp_backwards",
                    "stamp_future",
                    "unknown_frame",
                ],
                anchor_in: ["non_finite", "not_a_rotation", "bad_covariance", "unknown_frame"],
                position_in: ["non_finite"],
            }
        )
        after = stamp + 10_000_000
        for k in range(40):
            g.send(imu_in, _oriented_imu(after + k * 5_000_000), 0.005)
        g.wait(
            lambda: max(_stamps_of(g.listener.messages[out])) >= after,
            "no fused pose for good samples after the bad ones",
        )
        poses = g.listener.messages[out]
        assert all(np.isfinite(m.pose.position.x) for m in poses)
        assert max(_stamps_of(poses)) < last + FUTURE_NS

    _run(ros_env, "cityar_tracker.fusion.fusion_node", "fusion", [], {out: PoseStamped}, body)


def _bag_frame() -> tuple[Any, Any, np.ndarray, np.ndarray]:
    """A frame of the shipped door-approach bag: its CompressedImage and CameraInfo, the true IMU
    orientation (x y z w) and camera position (map, m) at its stamp."""
    from cityar_tracker.graph.graph_scoring import open_bag

    wanted = ("/phone/camera/image_raw/compressed", "/phone/camera/camera_info")
    truth = ("/ground_truth/imu_pose", "/ground_truth/camera_pose")
    got: dict[str, list] = {t: [] for t in (*wanted, *truth)}
    with open_bag(BAG) as reader:
        conns = [c for c in reader.connections if c.topic in got]
        for conn, _, raw in reader.messages(connections=conns):
            got[conn.topic].append(reader.deserialize(raw, conn.msgtype))
    image = got[wanted[0]][60]
    (stamp,) = _stamps_of([image])

    def at_stamp(msgs: list) -> Any:
        return min(msgs, key=lambda m: abs(_stamps_of([m])[0] - stamp))

    o = at_stamp(got[truth[0]]).pose.orientation
    p = at_stamp(got[truth[1]]).pose.position
    return image, got[wanted[1]][60], np.array([o.x, o.y, o.z, o.w]), np.array([p.x, p.y, p.z])


def test_absolute_pose_node_and_its_service(ros_env: dict[str, str], lod4_db: Path) -> None:
    from sensor_msgs.msg import CameraInfo, CompressedImage

    from cityar_msgs.srv import EstimateAbsolutePose

    image_in, raw_in = "/phone/camera/image_raw/compressed", "/phone/camera/image_raw"
    info_in, imu_in, position_in = (
        "/phone/camera/camera_info",
        "/cityar/imu/data",
        "/cityar/position",
    )
    service = "/cityar/estimate_absolute_pose"
    bag_image, bag_info, q_imu_xyzw, p_cam_map_m = _bag_frame()

    def info_msg(stamp_ns: int, k: list[float]) -> Any:
        msg = _camera_info(stamp_ns, k, int(bag_info.width), int(bag_info.height))
        msg.d = [float(v) for v in bag_info.d]
        return msg

    def body(g: Graph) -> None:
        client = g.listener.node.create_client(EstimateAbsolutePose, service)
        g.wait(lambda: client.service_is_ready(), "no pose service", 30.0)

        def call(request: Any) -> Any:
            future = client.call_async(request)
            g.wait(future.done, "service call timed out", 60.0)
            return future.result()

        stamp = T0_NS
        k_bag = [float(v) for v in bag_info.k]
        g.send(info_in, info_msg(stamp, k_bag), 0.2)
        g.send(imu_in, _oriented_imu(stamp, q_xyzw=q_imu_xyzw))
        coarse = p_cam_map_m + np.array([0.8, -0.6, 0.3])
        g.send(position_in, _pose_cov(stamp, position=coarse, cov=np.eye(6) * 1.5**2))
        good = _compressed(stamp, bytes(bag_image.data), bag_image.format)
        g.send(image_in, good, 0.2)
        g.send(info_in, info_msg(stamp + 1, [math.nan] * 9))
        g.send(info_in, info_msg(stamp + 2, [0.0] * 9))
        g.send(image_in, _compressed(stamp + 3, b""))
        g.send(image_in, _compressed(stamp + 4, bytes(bag_image.data)[:20]))
        g.send(image_in, _compressed(stamp + 5, _jpeg_bomb()))
        g.send(image_in, _compressed(stamp + 6, bytes(bag_image.data), "png"))
        g.send(image_in, _compressed(stamp + 7, b"GIF89a" + bytes(100)))
        g.send(image_in, _compressed(stamp + FUTURE_NS, bytes(bag_image.data)))
        g.send(raw_in, _raw_image(stamp + 8, 640, 480, 640, 640 * 480))
        g.send(raw_in, _raw_image(stamp + 9, 640, 480, 1920, 1000))
        g.send(imu_in, _oriented_imu(stamp + 10, q_xyzw=(0.0, 0.0, 0.0, 0.0)))
        g.send(position_in, _pose_cov(stamp + 11, position=(math.nan, 0.0, 0.0)))
        g.send(position_in, _pose_cov(stamp + 12, frame_id="odom"))
        g.expect_drops(
            {
                info_in: ["bad_camera_matrix"],
                image_in: [
                    "empty_image",
                    "undecodable",
                    "pixel_budget",
                    "size_mismatch",
                    "unknown_encoding",
                    "stamp_future",
                ],
                raw_in: ["size_mismatch", "truncated_image"],
                imu_in: ["not_a_rotation"],
                position_in: ["non_finite", "unknown_frame"],
            }
        )
        bomb = EstimateAbsolutePose.Request()
        bomb.compressed_image = CompressedImage(format="jpeg", data=_jpeg_bomb())
        bomb.camera_info = info_msg(stamp, k_bag)
        refused = call(bomb)
        assert not refused.success and "pixel_budget" in refused.message
        nan_k = EstimateAbsolutePose.Request()
        nan_k.compressed_image = good
        nan_k.camera_info = CameraInfo(k=[math.nan] * 9, width=640, height=480)
        refused = call(nan_k)
        assert not refused.success and "bad_camera_matrix" in refused.message
        g.expect_drops({service: ["pixel_budget", "bad_camera_matrix"]})
        answer = call(EstimateAbsolutePose.Request(use_latest_image=True))
        assert answer.success, answer.message

    _run(
        ros_env,
        "cityar_tracker.absolute_pose.absolute_pose_node",
        "absolute_pose",
        ["-p", f"db:={lod4_db}"],
        {},
        body,
    )


def test_render_node(ros_env: dict[str, str], tmp_path: Path) -> None:
    image_in, info_in, pose_in = (
        "/phone/camera/image_raw/compressed",
        "/phone/camera/camera_info",
        "/cityar/camera_pose",
    )

    def pose(stamp_ns: int, x: float = 0.0, frame_id: str = "map") -> Any:
        from geometry_msgs.msg import PoseStamped

        msg = _stamp(PoseStamped(), stamp_ns, frame_id)
        msg.pose.position.x = x
        msg.pose.orientation.w = 1.0
        return msg

    def body(g: Graph) -> None:
        stamp = T0_NS
        g.send(info_in, _camera_info(stamp, K_GOOD), 0.2)
        good = png_bytes(np.full((480, 640, 3), 90, np.uint8))
        g.send(image_in, _compressed(stamp, good, "png"), 0.2)
        g.send(info_in, _camera_info(stamp + 1, [math.nan] * 9))
        g.send(image_in, _compressed(stamp + 2, _jpeg_bomb()))
        g.send(image_in, _compressed(stamp + 3, b""))
        small = png_bytes(np.full((48, 64, 3), 90, np.uint8))
        g.send(image_in, _compressed(stamp + 4, small, "png"))
        g.send(pose_in, pose(stamp, x=math.nan))
        g.send(pose_in, pose(stamp, frame_id="odom"))
        g.expect_drops(
            {
                info_in: ["bad_camera_matrix"],
                image_in: ["pixel_budget", "empty_image", "size_mismatch"],
                pose_in: ["non_finite", "unknown_frame"],
            }
        )
        taken = g.accepted(image_in)
        g.send(pose_in, pose(stamp + S))
        g.send(image_in, _compressed(stamp + S, good, "png"))
        g.wait(lambda: g.accepted(image_in) > taken, "good frame not taken after bad ones")

    _run(
        ros_env,
        "cityar_render.render_node",
        "render",
        ["-p", f"rrd_path:={tmp_path / 'hostile.rrd'}", "-p", "use_sun:=false"],
        {},
        body,
    )
