"""Pairing-token guessing, rate-limited per remote address (pure core: no aiohttp, no ROS).

The pairing token is 128 random bits, so guessing it is hopeless; the back-off keeps a guesser
from costing the bridge a TLS handshake and a log line per try at line rate. After
``free_failures`` wrong tokens from one address, that address waits ``base_s`` before its next
try, doubling with each further wrong token up to ``max_s``; while it waits, its requests are
refused without looking at the token (so waiting out the back-off is the only way on). A right
token clears the address's record; so does ``forget_s`` without a wrong one. At most
``max_remotes`` addresses are remembered (the least recently failed one is forgotten first), so
a guesser with many addresses costs bounded memory.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class _Record:
    failures: int = 0
    last_failure_ns: int = 0
    blocked_until_ns: int = 0


class PairingBackoff:
    """Wrong-token counts and back-off per remote address; times in monotonic ns."""

    def __init__(
        self,
        free_failures: int = 5,
        base_s: float = 1.0,
        max_s: float = 60.0,
        forget_s: float = 600.0,
        max_remotes: int = 4096,
    ) -> None:
        self.free_failures = free_failures
        self.base_ns = int(base_s * 1e9)
        self.max_ns = int(max_s * 1e9)
        self.forget_ns = int(forget_s * 1e9)
        self.max_remotes = max_remotes
        self._records: dict[str, _Record] = {}

    def retry_after_s(self, remote: str, now_ns: int) -> float:
        """Seconds ``remote`` must still wait before its token is looked at; 0: it may try."""
        record = self._records.get(remote)
        if record is None:
            return 0.0
        if now_ns - record.last_failure_ns > self.forget_ns:
            del self._records[remote]
            return 0.0
        return max(0, record.blocked_until_ns - now_ns) * 1e-9

    def failed(self, remote: str, now_ns: int) -> None:
        """A wrong token from ``remote``: past the free ones, its back-off starts or doubles."""
        record = self._records.pop(remote, None) or _Record()
        # Re-inserted last: the dict's order is the order of last failures, oldest first.
        self._records[remote] = record
        record.failures += 1
        record.last_failure_ns = now_ns
        excess = record.failures - self.free_failures
        if excess > 0:
            wait_ns = min(self.max_ns, self.base_ns << min(excess - 1, 32))
            record.blocked_until_ns = now_ns + wait_ns
        while len(self._records) > self.max_remotes:
            del self._records[next(iter(self._records))]

    def succeeded(self, remote: str) -> None:
        """The right token from ``remote``: its record is cleared."""
        self._records.pop(remote, None)

    @property
    def remotes(self) -> int:
        """How many addresses are remembered."""
        return len(self._records)
