"""`cityar bridge`: serve the phone page over HTTPS and stream the phone's sensors into the graph.

Also runs as a node process: ``python -m cityar_tracker.bridge.bridge_command [options] --ros-args …``.
Prints the page URL with its pairing token and a terminal QR code of it; stops cleanly on
SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import ipaddress
import secrets
import signal
import socket
import ssl
import sys
import threading
from pathlib import Path

from cityar_tracker.bridge.bridge_protocol import (
    BRIDGE_PIXEL_BUDGET,
    MotionConvention,
    load_calibration_yaml,
)
from cityar_tracker.errors import TrackerError

NODE_NAME = "phone_bridge"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--host",
        help="interface address to serve on besides loopback (default: the one with the default "
        "route; 127.0.0.1: loopback only)",
    )
    parser.add_argument("--port", type=int, default=8443, help="TCP port (0: any free port)")
    parser.add_argument("--cert", type=Path, help="PEM certificate (default: a kept self-signed)")
    parser.add_argument("--key", type=Path, help="PEM private key of --cert")
    parser.add_argument("--camera-info", type=Path, metavar="YAML", help="ROS calibration YAML")
    parser.add_argument("--token", help="pairing token (default: a new random one per start)")
    parser.add_argument(
        "--motion-convention",
        choices=["auto", *(c.value for c in MotionConvention)],
        default="auto",
        help="sign of DeviceMotion accelerationIncludingGravity (auto: by the browser)",
    )
    parser.add_argument(
        "--sensorlogger-ios",
        action="store_true",
        help="Sensor Logger runs on iOS without 'Standardise Units & Frames'",
    )
    parser.add_argument(
        "--max-message-kib", type=int, default=4096, help="WebSocket per-message size cap"
    )
    parser.add_argument(
        "--max-push-kib", type=int, default=16384, help="Sensor Logger per-request size cap"
    )
    parser.add_argument(
        "--rate-limit-hz", type=float, default=1000.0, help="messages per second per client"
    )
    parser.add_argument(
        "--max-connections", type=int, default=16, help="concurrent page connections"
    )
    parser.add_argument(
        "--max-image-mpx",
        type=float,
        default=BRIDGE_PIXEL_BUDGET / 1e6,
        help="largest camera frame passed on, megapixels (read from the JPEG header; "
        "default 4K UHD)",
    )
    parser.add_argument("--no-qr", action="store_true", help="print the URL only")


def default_interface_address() -> str | None:
    """The local address of the default route (no packet is sent), None when offline."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect(("192.0.2.1", 9))  # TEST-NET-1: never routed, only selects a route
            address = probe.getsockname()[0]
        except OSError:
            return None
    return None if ipaddress.ip_address(address).is_loopback else address


def bind_hosts(host: str | None) -> list[str]:
    """Loopback plus the chosen interface; a wildcard address is refused."""
    if host in ("0.0.0.0", "::", ""):
        raise TrackerError(f"--host {host!r} would bind every interface: give one address")
    chosen = host if host is not None else default_interface_address()
    return list(dict.fromkeys(["127.0.0.1", *([chosen] if chosen else [])]))


def _ssl_context(args: argparse.Namespace, hosts: list[str]) -> ssl.SSLContext:
    from cityar_tracker.bridge.certificates import ensure_certificate

    if (args.cert is None) != (args.key is None):
        raise TrackerError("give --cert and --key together")
    if args.cert is None:
        pair = ensure_certificate(hosts)
        cert_path, key_path = pair.cert_path, pair.key_path
    else:
        cert_path, key_path = args.cert, args.key
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    context.minimum_version = ssl.TLSVersion.TLSv1_2
    try:
        context.load_cert_chain(cert_path, key_path)
    except (OSError, ssl.SSLError) as err:
        raise TrackerError(f"cannot load certificate {cert_path} / key {key_path}: {err}") from None
    return context


def _print_pairing(url: str, qr: bool) -> None:
    print(f"cityar bridge: open {url}", flush=True)
    if qr:
        import segno

        segno.make(url, error="l").terminal(compact=True)
    sys.stdout.flush()


def _spin(executor) -> None:
    from rclpy.executors import ExternalShutdownException

    with contextlib.suppress(ExternalShutdownException):
        executor.spin()


async def _serve(args: argparse.Namespace, ros_args: list[str]) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from cityar_ros.ros_env import apply_to_current_process
    from cityar_tracker.bridge.bridge_publisher import PhonePublisher
    from cityar_tracker.bridge.bridge_server import BridgeServer, BridgeSettings

    if not args.max_image_mpx > 0:
        raise TrackerError(f"--max-image-mpx must be above 0, got {args.max_image_mpx}")
    hosts = bind_hosts(args.host)
    context = _ssl_context(args, hosts)
    calibration = None
    if args.camera_info is not None:
        try:
            text = args.camera_info.read_text()
        except OSError as err:
            raise TrackerError(f"cannot read {args.camera_info}: {err.strerror}") from None
        calibration = load_calibration_yaml(text, str(args.camera_info))
    convention = (
        None if args.motion_convention == "auto" else MotionConvention(args.motion_convention)
    )
    settings = BridgeSettings(
        token=args.token or secrets.token_urlsafe(16),
        max_message_bytes=args.max_message_kib * 1024,
        max_push_bytes=args.max_push_kib * 1024,
        rate_hz=args.rate_limit_hz,
        burst=args.rate_limit_hz / 2,
        motion_convention=convention,
        sensorlogger_ios=args.sensorlogger_ios,
        max_connections=args.max_connections,
        max_image_pixels=int(args.max_image_mpx * 1e6),
    )
    apply_to_current_process()
    # asyncio owns SIGINT/SIGTERM: rclpy's own handler would leave the server running.
    rclpy.init(args=["--ros-args", *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(NODE_NAME)
    server = BridgeServer(settings, PhonePublisher(node, calibration))
    # Publishing needs no executor; spinning keeps the node's parameter services answering.
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=_spin, args=(executor,), daemon=True)
    spinner.start()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, stop.set)
    try:
        await server.start(hosts, args.port, context)
        port = server.ports[-1]
        for host in hosts:
            print(f"cityar bridge: listening on https://{host}:{port}/", flush=True)
        _print_pairing(f"https://{hosts[-1]}:{port}/?token={settings.token}", qr=not args.no_qr)
        await stop.wait()
        print("cityar bridge: stopping", flush=True)
    finally:
        await server.stop()
        executor.shutdown()
        spinner.join(timeout=2.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def run(args: argparse.Namespace, ros_args: list[str] | None = None) -> int:
    try:
        return asyncio.run(_serve(args, ros_args or []))
    except TrackerError as err:
        print(f"cityar bridge: {err}", file=sys.stderr)
        return 1


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ros_args: list[str] = []
    if "--ros-args" in argv:
        cut = argv.index("--ros-args")
        argv, ros_args = argv[:cut], argv[cut + 1 :]
    parser = argparse.ArgumentParser(prog="cityar bridge", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv), ros_args)


if __name__ == "__main__":
    sys.exit(main())
