"""Pairing-token back-off per remote address: free tries, doubling wait, ceiling, forgetting."""

from __future__ import annotations

from cityar_tracker.bridge.pairing_backoff import PairingBackoff

S = 1_000_000_000  # ns per second


def test_free_failures_then_a_doubling_wait_up_to_the_ceiling():
    backoff = PairingBackoff(free_failures=3, base_s=1.0, max_s=4.0)
    waits = []
    for _ in range(7):
        waits.append(backoff.retry_after_s("10.0.0.1", 0))
        backoff.failed("10.0.0.1", 0)
    waits.append(backoff.retry_after_s("10.0.0.1", 0))
    assert waits == [0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 4.0, 4.0]
    assert backoff.retry_after_s("10.0.0.1", 3 * S) == 1.0
    assert backoff.retry_after_s("10.0.0.2", 0) == 0.0


def test_a_right_token_or_a_quiet_spell_clears_the_record():
    backoff = PairingBackoff(free_failures=1, base_s=1.0, forget_s=60.0)
    for remote in ("a", "b"):
        backoff.failed(remote, 0)
        backoff.failed(remote, 0)
    backoff.succeeded("a")
    assert backoff.retry_after_s("a", 0) == 0.0
    assert backoff.retry_after_s("b", 30 * S) == 0.0  # waited out, still remembered
    backoff.failed("b", 30 * S)
    assert backoff.retry_after_s("b", 30 * S) == 2.0  # the second past the free one: doubled
    assert backoff.retry_after_s("b", 91 * S) == 0.0
    assert backoff.remotes == 0


def test_memory_is_bounded_by_forgetting_the_least_recent_guesser():
    backoff = PairingBackoff(free_failures=0, max_remotes=100)
    for i in range(1000):
        backoff.failed(f"2001:db8::{i:x}", i)
    assert backoff.remotes == 100
    assert backoff.retry_after_s("2001:db8::0", 1000) == 0.0
    assert backoff.retry_after_s(f"2001:db8::{999:x}", 999) == 1.0
