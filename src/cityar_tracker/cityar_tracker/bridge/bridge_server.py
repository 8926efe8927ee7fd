"""The phone bridge's HTTPS server: the page, its WebSocket, and Sensor Logger's HTTP push.

aiohttp, no ROS: received messages become samples (``bridge_protocol``) handed to a
:class:`SampleSink` (the ROS publisher in production). Security at the door: every data endpoint
wants the pairing token (missing → 401, wrong → 403, before any WebSocket upgrade), a browser's
``Origin`` must be the bridge itself, messages have a size cap and clients a rate limit, and only
the addresses given are bound. A bad message is dropped and counted, never fatal.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import itertools
import ssl
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Protocol
from urllib.parse import urlsplit

from aiohttp import WebSocketError, WSCloseCode, WSMsgType, web

from cityar_tracker.bridge.bridge_protocol import (
    BrowserSession,
    MotionConvention,
    Sample,
    SensorLoggerSession,
    SessionCounters,
    TokenBucket,
    parse_sensorlogger_body,
)
from cityar_tracker.errors import TrackerError

WEB_DIR = Path(str(files("cityar_tracker.bridge") / "web"))
_STATIC = {"/": "index.html", "/bridge.js": "bridge.js"}
_CONTENT_TYPES = {".html": "text/html", ".js": "text/javascript"}
_SECURITY_HEADERS = {
    "Cache-Control": "no-store",
    "Content-Security-Policy": "default-src 'self'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' blob: data:; "
    "media-src 'self' blob:",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}
_MAX_SENSORLOGGER_DEVICES = 16
_KEEP_CLOSED_CLIENTS = 32


class SampleSink(Protocol):
    """Where samples go (the ROS publisher in production)."""

    def publish(self, samples: Sequence[Sample]) -> None: ...


@dataclass
class BridgeSettings:
    """What the server enforces; sizes in bytes, rates in messages per second per client."""

    token: str
    max_message_bytes: int = 4 * 1024 * 1024
    max_push_bytes: int = 16 * 1024 * 1024
    rate_hz: float = 1000.0
    burst: float = 500.0
    push_rate_hz: float = 50.0
    motion_convention: MotionConvention | None = None
    sensorlogger_ios: bool = False
    stats_interval_s: float = 1.0
    max_connections: int = 16


@dataclass
class _Client:
    kind: str
    remote: str
    counters: SessionCounters
    connected_ns: int = field(default_factory=time.time_ns)
    clock_offset_ns: int | None = None
    open: bool = True

    def as_json(self) -> dict:
        return {
            "kind": self.kind,
            "remote": self.remote,
            "open": self.open,
            "samples": dict(self.counters.samples),
            "dropped": dict(self.counters.dropped),
            "clock_offset_ns": self.clock_offset_ns,
        }


class BridgeServer:
    """The aiohttp application and its bound sites; use as ``async with`` or start/stop."""

    def __init__(self, settings: BridgeSettings, sink: SampleSink) -> None:
        self.settings = settings
        self.sink = sink
        self._clients: dict[int, _Client] = {}
        self._ids = itertools.count(1)
        self._sockets: set[web.WebSocketResponse] = set()
        self._sensorlogger: dict[str, tuple[SensorLoggerSession, int]] = {}
        self._push_buckets: dict[str, TokenBucket] = {}
        self._refused: dict[str, int] = {}
        self._runner: web.AppRunner | None = None
        self.app = web.Application(client_max_size=settings.max_push_bytes)
        self.app.router.add_get("/", self._static)
        self.app.router.add_get("/bridge.js", self._static)
        self.app.router.add_get("/ws", self._websocket)
        self.app.router.add_post("/sensorlogger", self._sensorlogger_push)
        self.app.router.add_get("/stats", self._stats)
        self.app.on_shutdown.append(self._close_sockets)

    async def start(self, hosts: Sequence[str], port: int, ssl_context: ssl.SSLContext) -> None:
        """Bind exactly ``hosts`` (never a wildcard address) on ``port`` (0: any free port)."""
        for host in hosts:
            if host in ("", "0.0.0.0", "::"):
                raise TrackerError("refusing to bind a wildcard address: name the interface")
        self._runner = web.AppRunner(self.app, access_log=None, handle_signals=False)
        await self._runner.setup()
        try:
            for host in hosts:
                await web.TCPSite(self._runner, host, port, ssl_context=ssl_context).start()
                if port == 0:
                    port = self.ports[-1]
        except OSError as err:
            await self._runner.cleanup()
            raise TrackerError(f"cannot listen on {host}:{port}: {err.strerror}") from None

    @property
    def ports(self) -> list[int]:
        """The bound TCP ports, one per site."""
        return [addr[1] for addr in self._runner.addresses] if self._runner else []

    async def stop(self) -> None:
        """Close every connection and unbind."""
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None

    def stats(self) -> dict:
        """Counters of every client seen, and of refused requests by reason."""
        return {
            "clients": {str(cid): c.as_json() for cid, c in self._clients.items()},
            "refused": dict(self._refused),
        }

    def _refuse(
        self, reason: str, error: type[web.HTTPException], detail: str = ""
    ) -> web.HTTPException:
        self._refused[reason] = self._refused.get(reason, 0) + 1
        return error(text=f"{reason}{': ' + detail if detail else ''}\n")

    def _authorize(self, request: web.Request) -> None:
        token = request.query.get("token")
        if not token:
            raise self._refuse("missing token", web.HTTPUnauthorized)
        if not hmac.compare_digest(token.encode(), self.settings.token.encode()):
            raise self._refuse("wrong token", web.HTTPForbidden)
        origin = request.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc != request.host:
            raise self._refuse("foreign origin", web.HTTPForbidden)

    async def _static(self, request: web.Request) -> web.StreamResponse:
        name = _STATIC[request.path]
        body = (WEB_DIR / name).read_bytes()
        content_type = _CONTENT_TYPES[Path(name).suffix]
        return web.Response(
            body=body, content_type=content_type, charset="utf-8", headers=_SECURITY_HEADERS
        )

    async def _stats(self, request: web.Request) -> web.StreamResponse:
        self._authorize(request)
        return web.json_response(self.stats())

    def _register(self, kind: str, request: web.Request, counters: SessionCounters) -> _Client:
        client = _Client(kind, str(request.remote), counters)
        self._clients[next(self._ids)] = client
        # A page that reconnects all day must not grow the table: forget the oldest closed.
        closed = [cid for cid, c in self._clients.items() if not c.open]
        for cid in closed[: max(0, len(closed) - _KEEP_CLOSED_CLIENTS)]:
            del self._clients[cid]
        return client

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        self._authorize(request)
        if len(self._sockets) >= self.settings.max_connections:
            raise self._refuse("too many connections", web.HTTPServiceUnavailable)
        ws = web.WebSocketResponse(
            max_msg_size=self.settings.max_message_bytes, heartbeat=15.0, compress=False
        )
        await ws.prepare(request)
        session = BrowserSession(convention=self.settings.motion_convention)
        client = self._register("browser", request, session.counters)
        bucket = TokenBucket(self.settings.rate_hz, self.settings.burst)
        self._sockets.add(ws)
        reporter = asyncio.create_task(self._report(ws, client))
        try:
            await self._receive(ws, session, client, bucket)
        finally:
            reporter.cancel()
            client.open = False
            self._sockets.discard(ws)
        return ws

    async def _receive(
        self,
        ws: web.WebSocketResponse,
        session: BrowserSession,
        client: _Client,
        bucket: TokenBucket,
    ) -> None:
        counters = session.counters
        for n in itertools.count():
            msg = await ws.receive()
            if msg.type in (WSMsgType.CLOSE, WSMsgType.CLOSING, WSMsgType.CLOSED):
                return
            if msg.type is WSMsgType.ERROR:
                error = msg.data
                too_big = isinstance(error, WebSocketError) and (
                    error.code == WSCloseCode.MESSAGE_TOO_BIG
                )
                counters.drop("oversize" if too_big else "protocol error")
                return
            recv_ns = time.time_ns()
            # A flooding client must not starve the others on this one event loop.
            if n % 32 == 31:
                await asyncio.sleep(0)
            if not bucket.allow(recv_ns):
                counters.drop("rate limit")
                continue
            try:
                if msg.type is WSMsgType.TEXT:
                    samples = session.handle_text(msg.data, recv_ns)
                elif msg.type is WSMsgType.BINARY:
                    samples = session.handle_binary(msg.data, recv_ns)
                else:
                    continue
            except TrackerError:
                counters.drop("malformed")
                continue
            client.clock_offset_ns = session.clock.offset_ns
            counters.count_samples(samples)
            if samples:
                self.sink.publish(samples)

    async def _report(self, ws: web.WebSocketResponse, client: _Client) -> None:
        """Tell the page what arrived, so it can show the bridge's side of the rates."""
        while not ws.closed:
            await asyncio.sleep(self.settings.stats_interval_s)
            if ws.closed:
                return
            report = client.as_json()
            with contextlib.suppress(ConnectionError):
                await ws.send_json(
                    {"type": "stats", "samples": report["samples"], "dropped": report["dropped"]}
                )

    async def _close_sockets(self, _app: web.Application) -> None:
        for ws in list(self._sockets):
            await ws.close(code=WSCloseCode.GOING_AWAY, message=b"bridge stopping")

    async def _sensorlogger_push(self, request: web.Request) -> web.StreamResponse:
        self._authorize(request)
        remote = str(request.remote)
        bucket = self._push_buckets.setdefault(
            remote, TokenBucket(self.settings.push_rate_hz, self.settings.push_rate_hz)
        )
        if not bucket.allow(time.time_ns()):
            raise self._refuse("push rate limit", web.HTTPTooManyRequests)
        try:
            body = await request.read()
        except web.HTTPRequestEntityTooLarge:
            self._refused["oversize push"] = self._refused.get("oversize push", 0) + 1
            raise
        recv_ns = time.time_ns()
        try:
            device_id, payload = parse_sensorlogger_body(body)
        except TrackerError as err:
            raise self._refuse("malformed push", web.HTTPBadRequest, str(err)) from None
        session, client_id = self._sensorlogger_session(device_id or remote, request)
        samples = session.handle_payload(payload, recv_ns)
        self._clients[client_id].clock_offset_ns = session.clock.offset_ns
        if samples:
            self.sink.publish(samples)
        return web.json_response({"accepted": len(samples)})

    def _sensorlogger_session(
        self, device: str, request: web.Request
    ) -> tuple[SensorLoggerSession, int]:
        if device not in self._sensorlogger:
            if len(self._sensorlogger) >= _MAX_SENSORLOGGER_DEVICES:
                raise self._refuse("too many push devices", web.HTTPTooManyRequests)
            session = SensorLoggerSession(ios=self.settings.sensorlogger_ios)
            self._register("sensorlogger", request, session.counters)
            self._sensorlogger[device] = (session, max(self._clients))
        return self._sensorlogger[device]
