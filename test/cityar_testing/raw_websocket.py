"""A WebSocket client over a plain TLS socket, for what a well-behaved client library never does:
declare a frame larger than it sends, or stop reading. Blocking sockets, one client per object.
"""

from __future__ import annotations

import base64
import os
import socket
import ssl
import struct

OPCODE_TEXT = 0x1
OPCODE_BINARY = 0x2
OPCODE_CLOSE = 0x8


class RawWebSocket:
    """One TLS connection to ``host:port``, upgraded on ``path_query`` (path and query string)."""

    def __init__(
        self,
        host: str,
        port: int,
        path_query: str,
        client_ssl: ssl.SSLContext,
        receive_buffer_bytes: int | None = None,
        timeout_s: float = 10.0,
    ) -> None:
        raw = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if receive_buffer_bytes is not None:
            # Before connect, so the advertised window is small from the first segment.
            raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer_bytes)
        raw.settimeout(timeout_s)
        raw.connect((host, port))
        self.sock = client_ssl.wrap_socket(raw, server_hostname=host)
        key = base64.b64encode(os.urandom(16)).decode()
        request = (
            f"GET {path_query} HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        )
        self.sock.sendall(request.encode())
        self.status = int(self._read_head().split(b" ", 2)[1])
        self._buffer = b""

    def _read_head(self) -> bytes:
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(1)
            if not chunk:
                raise ConnectionError("closed during the handshake")
            head += chunk
        return head

    def send_frame_header(self, opcode: int, declared_bytes: int) -> bytes:
        """A masked, final frame header declaring ``declared_bytes`` of payload; returns the
        mask the payload must be masked with."""
        mask = os.urandom(4)
        if declared_bytes < 126:
            length = struct.pack("!B", 0x80 | declared_bytes)
        elif declared_bytes < 1 << 16:
            length = struct.pack("!BH", 0x80 | 126, declared_bytes)
        else:
            length = struct.pack("!BQ", 0x80 | 127, declared_bytes)
        self.sock.sendall(struct.pack("!B", 0x80 | opcode) + length + mask)
        return mask

    def send(self, opcode: int, payload: bytes) -> None:
        mask = self.send_frame_header(opcode, len(payload))
        self.sock.sendall(bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))

    def send_masked_part(self, mask: bytes, payload: bytes) -> None:
        """Payload bytes of a frame whose header was sent, from its start."""
        self.sock.sendall(bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))

    def receive_frame(self) -> tuple[int, bytes]:
        """(opcode, payload) of the next frame from the server (unmasked)."""
        b0, b1 = self._read(2)
        length = b1 & 0x7F
        if length == 126:
            (length,) = struct.unpack("!H", self._read(2))
        elif length == 127:
            (length,) = struct.unpack("!Q", self._read(8))
        return b0 & 0x0F, self._read(length)

    def _read(self, n: int) -> bytes:
        while len(self._buffer) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("closed by the server")
            self._buffer += chunk
        out, self._buffer = self._buffer[:n], self._buffer[n:]
        return out

    def close(self) -> None:
        self.sock.close()


def close_code(payload: bytes) -> int:
    """The status code of a close frame's payload."""
    return struct.unpack("!H", payload[:2])[0]
