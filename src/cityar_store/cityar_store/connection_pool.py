"""Database connections shared by threads: each use takes an idle one (opening one when none is
idle) and gives it back, so the threads of a multi-threaded executor share the ones already
open. One pool for both backends; what a connection is and when it is spent is theirs."""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Generic, Protocol, TypeVar


class _Closable(Protocol):
    def close(self) -> None: ...


C = TypeVar("C", bound=_Closable)


class ConnectionPool(Generic[C]):
    """Connections made by ``open_connection``; one for which ``spent`` is true after a use (a
    server closed it) is dropped instead of given back. Errors of the block pass through."""

    def __init__(
        self, open_connection: Callable[[], C], spent: Callable[[C], bool] = lambda _c: False
    ) -> None:
        self._open = open_connection
        self._spent = spent
        self._idle: queue.SimpleQueue[C] = queue.SimpleQueue()
        self._all: list[C] = []
        self._lock = threading.Lock()

    def close(self) -> None:
        """Close every connection."""
        with self._lock:
            for conn in self._all:
                conn.close()
            self._all.clear()
            self._idle = queue.SimpleQueue()

    @contextmanager
    def connection(self) -> Iterator[C]:
        """An idle connection for the duration of the block."""
        try:
            conn = self._idle.get_nowait()
        except queue.Empty:
            conn = self._open()
            with self._lock:
                self._all.append(conn)
        try:
            yield conn
        finally:
            if self._spent(conn):
                with self._lock:
                    self._all.remove(conn)
            else:
                self._idle.put(conn)
