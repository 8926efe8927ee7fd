"""The fusion node latches the phone's camera → IMU mounting on /tf_static (transient local, as
tf2's static broadcaster): a viewer that subscribes after the node started still gets it, with
the mounting of the node's ``screen_orientation``."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cityar_ros.phone_frames import t_cam_from_imu
from cityar_testing.node_process import start_node, stop_node

pytestmark = pytest.mark.graph


def test_the_camera_imu_mounting_is_latched_on_tf_static(ros_env: dict[str, str]) -> None:
    from tf2_msgs.msg import TFMessage

    from cityar_ros.tf_messages import STATIC_TF_QOS
    from cityar_testing.ros_listener import Listener

    node = start_node(
        "cityar_tracker.fusion.fusion_node",
        ros_env,
        "--ros-args",
        "-p",
        "screen_orientation:=landscape",
    )
    try:
        # The first viewer sees the node come up; the second joins after it published.
        for viewer in ("first", "late"):
            with Listener(ros_env, {"/tf_static": TFMessage}, qos=STATIC_TF_QOS) as listener:
                got = listener.wait_for(lambda: listener.count("/tf_static") > 0, 30.0)
                assert got, f"{viewer} viewer got no /tf_static:\n{stop_node(node)[-3000:]}"
                (msg,) = listener.messages["/tf_static"]
        (tf,) = msg.transforms
        assert (tf.header.frame_id, tf.child_frame_id) == ("camera_optical", "phone_imu")
        q, p = tf.transform.rotation, tf.transform.translation
        r = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        np.testing.assert_allclose(r, t_cam_from_imu("landscape")[:3, :3], atol=1e-9)
        assert (p.x, p.y, p.z) == (0.0, 0.0, 0.0)
    finally:
        stop_node(node)


def test_a_recording_keeps_tf_static_latched(tmp_path: Path, ros_env: dict[str, str]) -> None:
    """A recorder started after the fusion node still records its /tf_static (it subscribes
    transient local where every publisher is), and `cityar play` of that bag latches it again
    for a viewer that joins after the message went out."""
    from tf2_msgs.msg import TFMessage

    from cityar_ros.tf_messages import STATIC_TF_QOS
    from cityar_testing.ros_listener import Listener

    node = start_node("cityar_tracker.fusion.fusion_node", ros_env)
    recorded = tmp_path / "recorded"
    try:
        with Listener(ros_env, {"/tf_static": TFMessage}, qos=STATIC_TF_QOS) as listener:
            got = listener.wait_for(lambda: listener.count("/tf_static") > 0, 30.0)
            assert got, stop_node(node)[-3000:]
            sent = listener.messages["/tf_static"][0]
        recorder = start_node(
            "cityar_tracker.cli", ros_env, "record", str(recorded), "--topics", "/tf_static"
        )
        try:
            with Listener(ros_env, {}) as probe:  # sees when the recorder has subscribed
                subscribed = probe.wait_for(
                    lambda: probe.node.count_subscribers("/tf_static") > 0, 30.0
                )
            assert subscribed, stop_node(recorder)[-3000:]
            time.sleep(1.0)  # the latched sample's delivery
        finally:
            out = stop_node(recorder, signal.SIGINT)
        assert recorder.returncode == 0, out[-3000:]
    finally:
        stop_node(node)
    assert "wrote 1 messages" in out, out[-3000:]

    player = start_node(
        "cityar_tracker.cli",
        ros_env,
        "play",
        str(recorded),
        "--quiet",
        "--delay",
        "0",
        "--linger",
        "30",
    )
    try:
        time.sleep(2.0)  # the one message went out before the viewer starts
        assert player.poll() is None, stop_node(player)[-3000:]
        with Listener(ros_env, {"/tf_static": TFMessage}, qos=STATIC_TF_QOS) as late:
            assert late.wait_for(lambda: late.count("/tf_static") > 0, 20.0)
            (replayed,) = late.messages["/tf_static"]
    finally:
        stop_node(player)
    assert replayed == sent
