"""The process environment every CityAR ROS 2 process runs with.

Kept in one place so the launcher, the tests and the CLI start nodes alike: FastDDS with the
large shared-memory segment, and the ros wheels' bootstrap re-run in each child.
"""

from __future__ import annotations

import os
import sys
from importlib.resources import files
from pathlib import Path

FASTDDS_PROFILE = Path(str(files("cityar_ros") / "fastdds_profile.xml"))
# The exit status of a node that failed on something a restart cannot change (bad parameters,
# a missing or damaged database): sysexits.h's EX_CONFIG. The launcher does not restart it.
EXIT_PERMANENT = 78


def node_env(
    base: dict[str, str] | None = None,
    domain_id: int | None = None,
    localhost_only: bool | None = None,
) -> dict[str, str]:
    """Environment for a child ROS 2 process.

    ``domain_id`` and ``localhost_only`` override ``ROS_DOMAIN_ID`` and
    ``ROS_AUTOMATIC_DISCOVERY_RANGE`` (tests isolate themselves with them).
    """
    env = dict(os.environ if base is None else base)
    # A child started with the guard set skips the venv's LD_LIBRARY_PATH setup (docs/PLATFORM.md).
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))
    env.setdefault("FASTDDS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    env["PYTHONUNBUFFERED"] = "1"
    bindir = str(Path(sys.executable).parent)
    if not env.get("PATH", "").startswith(bindir):
        env["PATH"] = f"{bindir}{os.pathsep}{env.get('PATH', '')}"
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    if localhost_only is not None:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST" if localhost_only else "SUBNET"
    return env


def apply_to_current_process() -> None:
    """Set the FastDDS profile for this process before rclpy.init (no-op when already set)."""
    os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))
    os.environ.setdefault("FASTDDS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))


def start_node(name: str, argv: list[str] | None = None, **init_kwargs):
    """The beginning of every node process: the FastDDS profile, ``rclpy.init`` with ``argv``
    (default ``sys.argv``, so ``--ros-args`` reach rclpy) and the node ``name``."""
    import rclpy

    apply_to_current_process()
    rclpy.init(args=sys.argv if argv is None else argv, **init_kwargs)
    return rclpy.create_node(name)


def exit_at_start(node, message: str) -> int:
    """A node that cannot start (bad parameters, no database): log ``message`` as fatal, end
    the node and rclpy, and return ``EXIT_PERMANENT``: the launcher gives up on the node at
    once and names ``message`` as the reason."""
    import rclpy

    node.get_logger().fatal(message)
    node.destroy_node()
    rclpy.try_shutdown()
    return EXIT_PERMANENT


def spin_until_shutdown(node) -> None:
    """Spin ``node`` until Ctrl-C, SIGTERM or the context's shutdown, then destroy it and shut
    rclpy down: the common end of every node process."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def command_as_node(prog: str, doc: str, add_arguments, run, argv: list[str] | None = None) -> int:
    """Run a `cityar` subcommand as a launched node: its own arguments come before
    ``--ros-args``, which go on to rclpy (node name, parameters, remaps)."""
    import argparse

    from rclpy.utilities import remove_ros_args

    argv = sys.argv if argv is None else argv
    parser = argparse.ArgumentParser(prog=prog, description=doc.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(remove_ros_args(argv)[1:])
    return run(args, ros_args=argv)
