"""Simulated phones for the bridge's load bench: N WebSocket clients speaking the page's protocol
(bridge_protocol, version 1), each sending DeviceMotion at ``imu_hz`` and 640×480 JPEG frames at
``fps``, paced on their own clocks. Run as its own process so the load it makes does not share a
GIL with the probe that times arrivals:

    python -m cityar_testing.phone_load --port P --token T --cafile cert.pem --phones 4 \\
        --seconds 10 --out sent.json

Every message carries its identity so the probe can time it against the send log: an IMU sample
``acc = [phone, (seq % 1000) / 100, 9.81]``, ``rot = [seq // 1000, 0, 0]`` (deg/s); a frame a JPEG
comment ``cityar-load p<phone> s<seq>``. ``--out`` gets ``{"imu": [[phone, seq, send_ns]...],
"image": [...], "errors": [...]}``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import re
import ssl
import struct
import sys
import time
from pathlib import Path

import aiohttp
import cv2
import numpy as np

JPEG_MAGIC = b"CJPG"
_COMMENT = re.compile(rb"cityar-load p(\d+) s(\d+)")


def facade_jpeg(width: int = 640, height: int = 480, quality: int = 80) -> bytes:
    """A camera-like frame (a door on a textured facade), so its size is a real frame's."""
    rng = np.random.default_rng(7)
    image = np.full((height, width, 3), (170, 190, 205), np.uint8)
    image = cv2.add(image, rng.integers(0, 40, image.shape, dtype=np.uint8))
    x0, y0 = width // 2 - width // 10, height // 4
    cv2.rectangle(image, (x0, y0), (x0 + width // 5, height - 10), (40, 60, 110), -1)
    cv2.rectangle(image, (x0, y0), (x0 + width // 5, height - 10), (20, 20, 20), 4)
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("OpenCV could not encode the load frame")
    return data.tobytes()


def tagged_jpeg(jpeg: bytes, phone: int, seq: int) -> bytes:
    """The JPEG with a COM segment naming phone and sequence number right after SOI."""
    comment = f"cityar-load p{phone} s{seq}".encode()
    return jpeg[:2] + b"\xff\xfe" + struct.pack(">H", len(comment) + 2) + comment + jpeg[2:]


def image_tag(jpeg: bytes) -> tuple[int, int] | None:
    """(phone, seq) of a tagged frame, None for another one."""
    match = _COMMENT.search(jpeg[:64])
    return None if match is None else (int(match.group(1)), int(match.group(2)))


def imu_tag(accel_x: float, accel_y: float, gyro_x_radps: float) -> tuple[int, int]:
    """(phone, seq) of an IMU sample sent by :func:`imu_message`."""
    return round(accel_x), round(np.degrees(gyro_x_radps)) * 1000 + round(accel_y * 100)


def imu_message(phone: int, seq: int) -> str:
    return json.dumps(
        {
            "type": "motion",
            "t": time.time() * 1e3,
            "acc": [float(phone), (seq % 1000) / 100, 9.81],
            "rot": [float(seq // 1000), 0.0, 0.0],
        }
    )


async def _phone(
    phone: int, url: str, ctx: ssl.SSLContext, args: argparse.Namespace, log: dict
) -> None:
    jpeg = facade_jpeg()
    async with aiohttp.ClientSession() as http:
        ws = await http.ws_connect(url, ssl=ctx, max_msg_size=0)
        await ws.send_str(json.dumps({"type": "hello", "v": 1, "ua": f"load phone {phone}"}))
        reader = asyncio.create_task(_drain(ws))
        start = time.monotonic()
        # A phone's sensors tick on their own: stagger the phones within one period.
        start += phone / (args.imu_hz * args.phones)
        imu_seq = image_seq = 0
        try:
            while True:
                next_imu = start + imu_seq / args.imu_hz
                next_image = start + image_seq / args.fps
                due = min(next_imu, next_image)
                if due - start >= args.seconds:
                    break
                await asyncio.sleep(max(0.0, due - time.monotonic()))
                if next_imu <= next_image:
                    log["imu"].append([phone, imu_seq, time.time_ns()])
                    await ws.send_str(imu_message(phone, imu_seq))
                    imu_seq += 1
                else:
                    frame = tagged_jpeg(jpeg, phone, image_seq)
                    header = JPEG_MAGIC + np.array([time.time() * 1e3], "<f8").tobytes()
                    log["image"].append([phone, image_seq, time.time_ns()])
                    await ws.send_bytes(header + frame)
                    image_seq += 1
        finally:
            reader.cancel()
            await ws.close()


async def _drain(ws: aiohttp.ClientWebSocketResponse) -> None:
    async for _msg in ws:
        pass  # the bridge's stats reports: read, as the page does


async def _main(args: argparse.Namespace) -> dict:
    ctx = ssl.create_default_context(cafile=args.cafile)
    url = f"https://127.0.0.1:{args.port}/ws?token={args.token}"
    log: dict = {"imu": [], "image": [], "errors": []}
    results = await asyncio.gather(
        *(_phone(p, url, ctx, args, log) for p in range(args.phones)), return_exceptions=True
    )
    log["errors"] = [repr(r) for r in results if isinstance(r, BaseException)]
    return log


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--token", required=True)
    parser.add_argument("--cafile", required=True)
    parser.add_argument("--phones", type=int, default=1)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--imu-hz", type=float, default=60.0)
    parser.add_argument("--fps", type=float, default=10.0)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    log = asyncio.run(_main(args))
    args.out.write_text(json.dumps(log))
    return 1 if log["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
