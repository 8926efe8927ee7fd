"""A probe node that publishes camera-sized Images at a fixed rate, stamped with the wall clock at
publish time, so a subscriber in another process measures the transport latency. Parameters:
``width``, ``height`` (px), ``rate_hz``, ``count``."""

from __future__ import annotations

import sys
import time


def main(argv: list[str] | None = None) -> int:
    import numpy as np
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    from cityar_ros.ros_env import apply_to_current_process

    apply_to_current_process()
    rclpy.init(args=sys.argv if argv is None else argv)
    node = rclpy.create_node("image_latency_probe")
    try:
        width = node.declare_parameter("width", 1280).value
        height = node.declare_parameter("height", 720).value
        rate_hz = node.declare_parameter("rate_hz", 30.0).value
        count = node.declare_parameter("count", 150).value
        pub = node.create_publisher(
            Image, "/probe/image_raw", QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
        )
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        pixels = np.random.default_rng(0).integers(0, 255, width * height * 3, np.uint8).tobytes()
        msg = Image(height=height, width=width, encoding="rgb8", step=width * 3, data=pixels)
        msg.header.frame_id = "camera_optical"
        period = 1.0 / rate_hz
        t_next = time.monotonic()
        for _ in range(count):
            msg.header.stamp = node.get_clock().now().to_msg()
            pub.publish(msg)
            t_next += period
            time.sleep(max(0.0, t_next - time.monotonic()))
        time.sleep(0.5)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
