"""The bridge server under hostile load: image headers, frame sizes, slow readers, token guessing,
reconnect storms. A real aiohttp server over TLS on loopback in this process (so its tasks,
sockets and buffers can be counted), real WebSocket clients (aiohttp, or a raw TLS socket for
what a client library never does); the sample sink is a list instead of the ROS publisher.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import ssl
import struct
import time
from collections.abc import AsyncIterator, Sequence
from pathlib import Path

import aiohttp
import cv2
import numpy as np
import psutil
import pytest

from cityar_testing.raw_websocket import (
    OPCODE_BINARY,
    OPCODE_CLOSE,
    OPCODE_TEXT,
    RawWebSocket,
    close_code,
)
from cityar_tracker.bridge.bridge_protocol import JPEG_MAGIC, ImageSample, MagSample, Sample
from cityar_tracker.bridge.bridge_server import BridgeServer, BridgeSettings
from cityar_tracker.bridge.certificates import make_self_signed

TOKEN = "a-pairing-token-for-tests"
HOST = "127.0.0.1"


class ListSink:
    """Keeps what the server would publish."""

    def __init__(self) -> None:
        self.samples: list[Sample] = []

    def publish(self, samples: Sequence[Sample]) -> None:
        self.samples.extend(samples)


@pytest.fixture(scope="module")
def tls(tmp_path_factory: pytest.TempPathFactory) -> tuple[ssl.SSLContext, ssl.SSLContext]:
    """(server, client) TLS contexts over one self-signed certificate for 127.0.0.1."""
    directory: Path = tmp_path_factory.mktemp("tls")
    cert, key = directory / "cert.pem", directory / "key.pem"
    make_self_signed([HOST], cert, key)
    server = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    server.load_cert_chain(cert, key)
    return server, ssl.create_default_context(cafile=str(cert))


@contextlib.asynccontextmanager
async def serving(
    tls: tuple[ssl.SSLContext, ssl.SSLContext], **settings: object
) -> AsyncIterator[tuple[BridgeServer, ListSink, int]]:
    sink = ListSink()
    server = BridgeServer(BridgeSettings(token=TOKEN, **settings), sink)
    await server.start([HOST], 0, tls[0])
    try:
        yield server, sink, server.ports[0]
    finally:
        await server.stop()


def _url(port: int, path: str = "/ws", token: str = TOKEN) -> str:
    return f"https://{HOST}:{port}{path}?token={token}"


def _jpeg(width: int = 8, height: int = 8) -> bytes:
    ok, data = cv2.imencode(".jpg", np.full((height, width, 3), 90, np.uint8))
    assert ok
    return data.tobytes()


def _claiming(jpeg: bytes, width: int, height: int) -> bytes:
    """The JPEG with its SOF0 header claiming another size (the scan data stays 8×8)."""
    sof = jpeg.index(b"\xff\xc0")
    return jpeg[: sof + 5] + struct.pack(">HH", height, width) + jpeg[sof + 9 :]


def _frame(jpeg: bytes) -> bytes:
    return JPEG_MAGIC + np.array([time.time() * 1e3], "<f8").tobytes() + jpeg


def _mag(x_ut: float) -> str:
    return json.dumps({"type": "mag", "t": time.time() * 1e3, "v": [x_ut, 0.0, -40.0]})


async def _until(condition, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached in time")
        await asyncio.sleep(0.01)


def _mags(sink: ListSink) -> list[float]:
    return [round(s.field_t[0] * 1e6, 3) for s in sink.samples if isinstance(s, MagSample)]


def test_images_are_refused_on_their_header_by_reason_and_the_connection_kept(tls):
    good = _jpeg()
    bomb = _claiming(good, 65000, 65000)  # ~600 bytes claiming 4.2 Gpx
    eight_k = _claiming(good, 7680, 4320)  # under the nodes' 50 Mpx, over the bridge's budget
    assert len(bomb) < 1000
    refused = {
        "image pixel_budget": [bomb, eight_k],
        "image truncated_image": [good[: len(good) // 2]],
        "image empty_image": [_claiming(good, 0, 8)],
        "image undecodable": [good[:4] + b"\x00" * 40],
    }

    async def scenario() -> tuple[dict, bool, ListSink]:
        async with serving(tls) as (server, sink, port), aiohttp.ClientSession() as http:
            ws = await http.ws_connect(_url(port), ssl=tls[1])
            for payloads in refused.values():
                for jpeg in payloads:
                    await ws.send_bytes(_frame(jpeg))
            await ws.send_bytes(_frame(good))
            await ws.send_str(_mag(7.0))
            await _until(lambda: _mags(sink) == [7.0])
            closed = ws.closed
            await ws.close()
            return server.stats(), closed, sink

    stats, closed, sink = asyncio.run(scenario())
    (client,) = stats["clients"].values()
    assert client["dropped"] == {reason: len(p) for reason, p in refused.items()}
    assert not closed
    images = [s for s in sink.samples if isinstance(s, ImageSample)]
    assert [(i.width_px, i.height_px, i.jpeg) for i in images] == [(8, 8, good)]


def test_a_frame_over_the_limit_is_refused_on_its_declared_length(tls):
    """The server answers 1009 when 1 KiB of a frame declaring 1 GiB has arrived: it read the
    length, not the payload. An HTTP push declaring too much is refused the same way (413)."""

    def oversize_frame(port: int) -> tuple[int, int]:
        raw = RawWebSocket(HOST, port, f"/ws?token={TOKEN}", tls[1])
        mask = raw.send_frame_header(OPCODE_BINARY, 1 << 30)
        raw.send_masked_part(mask, bytes(1024))
        opcode, payload = raw.receive_frame()
        raw.close()
        return opcode, close_code(payload)

    def oversize_push(port: int) -> bytes:
        with (
            socket.create_connection((HOST, port), timeout=10) as plain,
            tls[1].wrap_socket(plain, server_hostname=HOST) as sock,
        ):
            sock.sendall(
                f"POST /sensorlogger?token={TOKEN} HTTP/1.1\r\nHost: {HOST}\r\n"
                f"Content-Type: application/json\r\nContent-Length: {1 << 30}\r\n\r\n{{}}".encode()
            )
            return sock.recv(4096)

    async def scenario() -> tuple[tuple[int, int], bytes, dict]:
        async with serving(tls, max_message_bytes=64 * 1024, max_push_bytes=64 * 1024) as (
            server,
            _sink,
            port,
        ):
            frame = await asyncio.to_thread(oversize_frame, port)
            push = await asyncio.to_thread(oversize_push, port)
            await _until(lambda: server.stats()["open_sockets"] == 0)
            return frame, push, server.stats()

    (opcode, code), push, stats = asyncio.run(scenario())
    assert (opcode, code) == (OPCODE_CLOSE, aiohttp.WSCloseCode.MESSAGE_TOO_BIG)
    assert push.startswith(b"HTTP/1.1 413")
    assert stats["refused"] == {"oversize push": 1}
    (client,) = stats["clients"].values()
    assert client["dropped"] == {"oversize": 1}


def test_a_client_that_does_not_read_is_not_buffered_for_and_is_cut_off(tls):
    """A page that sends but never reads: its reports stop while the unsent backlog is over the
    cap (the backlog stays bounded), it is cut off after ``slow_client_close_s``, and a reading
    client beside it keeps its samples and reports."""
    backlog_cap = 16 * 1024

    def stalled(port: int, stop: asyncio.Event) -> None:
        raw = RawWebSocket(HOST, port, f"/ws?token={TOKEN}", tls[1], receive_buffer_bytes=4096)
        try:
            while not stop.is_set():
                raw.send(OPCODE_TEXT, _mag(1.0).encode())
                time.sleep(0.002)
        except OSError:
            pass  # cut off by the server: what the test waits for
        finally:
            raw.close()

    async def scenario() -> tuple[dict, int, list[float]]:
        async with (
            serving(
                tls,
                stats_interval_s=0.0002,
                report_backlog_bytes=backlog_cap,
                socket_send_buffer_bytes=8 * 1024,
                slow_client_close_s=1.0,
                heartbeat_s=60.0,
            ) as (server, sink, port),
            aiohttp.ClientSession() as http,
        ):
            reader = await http.ws_connect(_url(port), ssl=tls[1])
            reports = 0
            stop = asyncio.Event()
            staller = asyncio.create_task(asyncio.to_thread(stalled, port, stop))

            def cut_off() -> bool:
                return any(
                    c["dropped"].get("slow client") for c in server.stats()["clients"].values()
                )

            deadline = time.monotonic() + 30.0
            while not cut_off() and time.monotonic() < deadline:
                await reader.send_str(_mag(2.0))
                with contextlib.suppress(TimeoutError):
                    while True:
                        msg = await reader.receive(timeout=0.005)
                        reports += msg.type is aiohttp.WSMsgType.TEXT
            stop.set()
            await staller
            await reader.close()
            await _until(lambda: server.stats()["open_sockets"] == 0)
            return server.stats(), reports, _mags(sink)

    stats, reports, mags = asyncio.run(scenario())
    stalled_client, reading_client = sorted(
        stats["clients"].values(), key=lambda c: c["reports_skipped"]
    )[::-1]
    assert stalled_client["dropped"].get("slow client") == 1
    assert stalled_client["reports_skipped"] > 0
    # Reports are queued only under the cap: the backlog exceeds it by one report at most.
    assert stalled_client["backlog_max_bytes"] <= backlog_cap + 1024
    assert reading_client["dropped"] == {} and reports > 0
    assert mags.count(2.0) == reading_client["samples"]["MagSample"]
    assert stats["open_sockets"] == 0


def test_wrong_tokens_back_off_per_address_with_429(tls):
    async def status(http: aiohttp.ClientSession, url: str) -> tuple[int, str | None]:
        async with http.get(url, ssl=tls[1]) as response:
            return response.status, response.headers.get("Retry-After")

    async def scenario() -> tuple[list, list, list, dict]:
        async with serving(tls, free_token_failures=3, token_backoff_base_s=2.0) as (
            server,
            _sink,
            port,
        ):
            other = aiohttp.TCPConnector(local_addr=("127.0.0.2", 0))
            async with aiohttp.ClientSession() as http, aiohttp.ClientSession(connector=other) as o:
                guesses = [await status(http, _url(port, "/stats", f"guess{i}")) for i in range(5)]
                # Right token, same address, while it waits: refused before the token is read.
                waiting = [await status(http, _url(port, "/stats"))]
                # Another address is not held up by this one's guessing.
                waiting.append(await status(o, _url(port, "/stats")))
                await asyncio.sleep(2.5)  # past the back-off
                after = [await status(http, _url(port, "/stats"))]
                after.append(await status(http, _url(port, "/stats", "guess-again")))
            return guesses, waiting, after, server.stats()

    guesses, waiting, after, stats = asyncio.run(scenario())
    # Three free wrong tokens, the fourth starts the back-off, the fifth is refused by it.
    assert [s for s, _ in guesses] == [403, 403, 403, 403, 429]
    assert guesses[4][1] == "2"
    assert waiting == [(429, "2"), (200, None)]
    # After the wait the right token is taken and clears the record: one wrong token is free.
    assert after == [(200, None), (403, None)]
    assert stats["refused"] == {"wrong token": 5, "token back-off": 2}


def test_a_reconnect_storm_leaves_no_client_socket_or_task_behind(tls):
    max_connections = 4

    def vanish(port: int, n: int) -> None:
        """Clients that upgrade, then reset the connection without a close frame."""
        for _ in range(n):
            raw = RawWebSocket(HOST, port, f"/ws?token={TOKEN}", tls[1])
            raw.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            raw.close()

    async def scenario() -> dict:
        me = psutil.Process()
        async with serving(tls, max_connections=max_connections) as (server, sink, port):
            async with aiohttp.ClientSession() as http:
                # Warm: the first connection loads what later ones reuse (TLS, caches).
                ws = await http.ws_connect(_url(port), ssl=tls[1])
                await ws.close()
            await _until(lambda: server.stats()["open_sockets"] == 0)
            tasks_before, fds_before = len(asyncio.all_tasks()), me.num_fds()
            sent = refused = 0
            for round_ in range(10):
                async with aiohttp.ClientSession() as http:

                    async def connect(i: int, http=http, round_=round_) -> aiohttp.ClientWebSocket:
                        ws = await http.ws_connect(_url(port), ssl=tls[1])
                        await ws.send_str(_mag(round_ * 100 + i))
                        return ws

                    results = await asyncio.gather(
                        *(connect(i) for i in range(12)), return_exceptions=True
                    )
                    held = [r for r in results if isinstance(r, aiohttp.ClientWebSocketResponse)]
                    assert len(held) <= max_connections
                    refused += sum(
                        isinstance(r, aiohttp.WSServerHandshakeError) and r.status == 503
                        for r in results
                    )
                    sent += len(held)
                    await _until(lambda s=sent: len(_mags(sink)) == s)
                    for ws in held:
                        await ws.close()
                    await _until(lambda: server.stats()["open_sockets"] == 0)
                await asyncio.to_thread(vanish, port, 3)
                await _until(lambda: server.stats()["open_sockets"] == 0)
            await asyncio.sleep(0.2)
            return {
                "stats": server.stats(),
                "tasks": (tasks_before, len(asyncio.all_tasks())),
                "fds": (fds_before, me.num_fds()),
                "sent": sent,
                "refused": refused,
            }

    out = asyncio.run(scenario())
    stats = out["stats"]
    assert out["tasks"][1] <= out["tasks"][0]
    assert out["fds"][1] <= out["fds"][0] + 2
    assert out["sent"] > 0 and out["refused"] > 0
    assert stats["refused"] == {"too many connections": out["refused"]}
    assert stats["open_sockets"] == 0
    assert not any(c["open"] for c in stats["clients"].values())
    # The table keeps the last 32 closed clients and the open ones: it does not grow with the
    # storm's 160 connections.
    assert len(stats["clients"]) <= 32 + max_connections
