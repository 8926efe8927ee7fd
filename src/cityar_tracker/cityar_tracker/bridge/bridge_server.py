"""The phone bridge's HTTPS server: the page, its WebSocket, and Sensor Logger's HTTP push.

aiohttp, no ROS: received messages become samples (``bridge_protocol``) handed to a
:class:`SampleSink` (the ROS publisher in production). Security at the door: every data endpoint
wants the pairing token (missing → 401, wrong → 403, before any WebSocket upgrade; an address
that keeps guessing waits, 429: ``pairing_backoff``), a browser's ``Origin`` must be the bridge
itself, messages have a size cap (checked on the frame's or request's declared length, before its
payload is read) and clients a rate limit, and only the addresses given are bound. A bad message
is dropped and counted, never fatal; an image is refused on its header (never decoded here) and
counted by the validation layer's reason. A client that does not read its reports is not sent
more while its backlog is over ``report_backlog_bytes``, and is cut off after
``slow_client_close_s`` of that; connection slots are taken before the upgrade, so a storm of
concurrent connects cannot pass ``max_connections``.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import itertools
import math
import socket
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
    BRIDGE_PIXEL_BUDGET,
    BrowserSession,
    MotionConvention,
    Sample,
    SensorLoggerSession,
    SessionCounters,
    TokenBucket,
    parse_sensorlogger_body,
)
from cityar_tracker.bridge.pairing_backoff import PairingBackoff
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
    # Largest camera frame passed on, px (bridge_protocol.BRIDGE_PIXEL_BUDGET: 4K UHD).
    max_image_pixels: int = BRIDGE_PIXEL_BUDGET
    heartbeat_s: float = 15.0
    # Unsent bytes (TLS and transport buffers) past which a client gets no report.
    report_backlog_bytes: int = 64 * 1024
    # The kernel's send buffer per WebSocket: a page only gets reports, and autotuning would let
    # a page that never reads hold megabytes of them in the kernel.
    socket_send_buffer_bytes: int = 64 * 1024
    # A client over that backlog this long is no reader: it is cut off and its slot freed.
    slow_client_close_s: float = 10.0
    # Wrong pairing tokens per address before the back-off (pairing_backoff), its first wait
    # and its ceiling.
    free_token_failures: int = 5
    token_backoff_base_s: float = 1.0
    token_backoff_max_s: float = 60.0


@dataclass
class _Client:
    kind: str
    remote: str
    counters: SessionCounters
    connected_ns: int = field(default_factory=time.time_ns)
    clock_offset_ns: int | None = None
    open: bool = True
    reports_sent: int = 0
    reports_skipped: int = 0
    # The largest unsent backlog seen right after a report was queued, bytes.
    backlog_max_bytes: int = 0

    def as_json(self) -> dict:
        return {
            "kind": self.kind,
            "remote": self.remote,
            "open": self.open,
            "samples": dict(self.counters.samples),
            "dropped": dict(self.counters.dropped),
            "clock_offset_ns": self.clock_offset_ns,
            "reports_sent": self.reports_sent,
            "reports_skipped": self.reports_skipped,
            "backlog_max_bytes": self.backlog_max_bytes,
        }


def _unsent_bytes(transport: asyncio.Transport) -> int:
    """Bytes written to ``transport`` and not yet handed to the kernel (TLS included); 0 once it
    is closing (a closed TLS transport has no buffer left to ask)."""
    return 0 if transport.is_closing() else transport.get_write_buffer_size()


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
        self._backoff = PairingBackoff(
            free_failures=settings.free_token_failures,
            base_s=settings.token_backoff_base_s,
            max_s=settings.token_backoff_max_s,
        )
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
        """Counters of every client seen, of refused requests by reason, and of what is held now
        (open WebSockets, addresses in the token back-off)."""
        return {
            "clients": {str(cid): c.as_json() for cid, c in self._clients.items()},
            "refused": dict(self._refused),
            "open_sockets": len(self._sockets),
            "backoff_remotes": self._backoff.remotes,
        }

    def _refuse(
        self,
        reason: str,
        error: type[web.HTTPException],
        detail: str = "",
        headers: dict[str, str] | None = None,
    ) -> web.HTTPException:
        self._refused[reason] = self._refused.get(reason, 0) + 1
        return error(text=f"{reason}{': ' + detail if detail else ''}\n", headers=headers)

    def _authorize(self, request: web.Request) -> None:
        remote = str(request.remote)
        now_ns = time.monotonic_ns()
        wait_s = self._backoff.retry_after_s(remote, now_ns)
        if wait_s > 0:
            raise self._refuse(
                "token back-off",
                web.HTTPTooManyRequests,
                f"too many wrong pairing tokens, retry in {wait_s:.1f} s",
                {"Retry-After": str(math.ceil(wait_s))},
            )
        token = request.query.get("token")
        if not token:
            raise self._refuse("missing token", web.HTTPUnauthorized)
        if not hmac.compare_digest(token.encode(), self.settings.token.encode()):
            self._backoff.failed(remote, now_ns)
            raise self._refuse("wrong token", web.HTTPForbidden)
        self._backoff.succeeded(remote)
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
            max_msg_size=self.settings.max_message_bytes,
            heartbeat=self.settings.heartbeat_s,
            compress=False,
        )
        # The slot is taken before the handshake's await: concurrent connects see it taken.
        self._sockets.add(ws)
        try:
            await ws.prepare(request)
            self._limit_send_buffer(request.transport)
            session = BrowserSession(
                convention=self.settings.motion_convention,
                pixel_budget=self.settings.max_image_pixels,
            )
            client = self._register("browser", request, session.counters)
            bucket = TokenBucket(self.settings.rate_hz, self.settings.burst)
            reporter = asyncio.create_task(self._report(ws, client, request.transport))
            try:
                await self._receive(ws, session, client, bucket)
            finally:
                reporter.cancel()
                client.open = False
                with contextlib.suppress(asyncio.CancelledError):
                    await reporter
        finally:
            self._sockets.discard(ws)
        return ws

    def _limit_send_buffer(self, transport: asyncio.Transport | None) -> None:
        sock = None if transport is None else transport.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(
                socket.SOL_SOCKET, socket.SO_SNDBUF, self.settings.socket_send_buffer_bytes
            )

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
            except TrackerError as err:
                counters.drop_error(err)
                continue
            client.clock_offset_ns = session.clock.offset_ns
            counters.count_samples(samples)
            if samples:
                self.sink.publish(samples)

    async def _report(
        self, ws: web.WebSocketResponse, client: _Client, transport: asyncio.Transport | None
    ) -> None:
        """Tell the page what arrived, so it can show the bridge's side of the rates; a page that
        does not read gets no more until its backlog drains, and is cut off if it never does."""
        settings = self.settings
        stuck_since: float | None = None
        while not ws.closed:
            await asyncio.sleep(settings.stats_interval_s)
            if ws.closed or transport is None or transport.is_closing():
                return
            if _unsent_bytes(transport) > settings.report_backlog_bytes:
                client.reports_skipped += 1
                now = time.monotonic()
                stuck_since = now if stuck_since is None else stuck_since
                if now - stuck_since > settings.slow_client_close_s:
                    client.counters.drop("slow client")
                    transport.abort()
                    return
                continue
            stuck_since = None
            report = client.as_json()
            message = {"type": "stats", "samples": report["samples"], "dropped": report["dropped"]}
            try:
                # Under the backlog cap the send only waits for a drain that a reader allows.
                await asyncio.wait_for(ws.send_json(message), settings.slow_client_close_s)
            except ConnectionError:
                return  # closed meanwhile (by the page, or the heartbeat): nothing to report to
            except TimeoutError:
                client.counters.drop("slow client")
                transport.abort()
                return
            client.reports_sent += 1
            client.backlog_max_bytes = max(client.backlog_max_bytes, _unsent_bytes(transport))

    async def _close_sockets(self, _app: web.Application) -> None:
        for ws in list(self._sockets):
            if ws.prepared:  # a slot taken by a handshake still under way has nothing to close
                await ws.close(code=WSCloseCode.GOING_AWAY, message=b"bridge stopping")

    async def _sensorlogger_push(self, request: web.Request) -> web.StreamResponse:
        self._authorize(request)
        remote = str(request.remote)
        bucket = self._push_buckets.setdefault(
            remote, TokenBucket(self.settings.push_rate_hz, self.settings.push_rate_hz)
        )
        if not bucket.allow(time.time_ns()):
            raise self._refuse("push rate limit", web.HTTPTooManyRequests)
        declared = request.content_length
        if declared is not None and declared > self.settings.max_push_bytes:
            # Refused on the declared length: not a byte of the body is buffered.
            raise self._oversize_push(declared)
        try:
            body = await request.read()
        except web.HTTPRequestEntityTooLarge:
            raise self._oversize_push(None) from None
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

    def _oversize_push(self, declared_bytes: int | None) -> web.HTTPException:
        self._refused["oversize push"] = self._refused.get("oversize push", 0) + 1
        return web.HTTPRequestEntityTooLarge(
            max_size=self.settings.max_push_bytes,
            actual_size=declared_bytes or self.settings.max_push_bytes + 1,
            # The unread body stays on the wire: the connection cannot carry another request.
            headers={"Connection": "close"},
        )

    def _sensorlogger_session(
        self, device: str, request: web.Request
    ) -> tuple[SensorLoggerSession, int]:
        if device not in self._sensorlogger:
            if len(self._sensorlogger) >= _MAX_SENSORLOGGER_DEVICES:
                raise self._refuse("too many push devices", web.HTTPTooManyRequests)
            session = SensorLoggerSession(
                ios=self.settings.sensorlogger_ios, pixel_budget=self.settings.max_image_pixels
            )
            self._register("sensorlogger", request, session.counters)
            self._sensorlogger[device] = (session, max(self._clients))
        return self._sensorlogger[device]
