"""Bench: fuzzing for a bounded time, hypothesis — the CityGML importer on mutated samples, the
bridge's message parser, the input validation layer (targets: ``cityar_testing.fuzz_inputs``).

Run: ``.venv/bin/pytest test/bench/bench_fuzz.py -s -o addopts=""``; seconds per target from
``CITYAR_FUZZ_S`` (default 60). Random seeds (a new run tries new inputs). Prints per target:
examples run, accepted, clean errors (the target's own error type), crashes. A crash's input is
saved under ``build/fuzz/`` (its repr) and fails the bench.
"""

from __future__ import annotations

import os
import time
import traceback
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from cityar_testing.fuzz_inputs import (
    ImportTarget,
    bridge_binary,
    bridge_text,
    check_bridge,
    check_validation,
    mutated_citygml,
    sensorlogger_body,
    validation_case,
)

BUDGET_S = float(os.environ.get("CITYAR_FUZZ_S", "60"))
REPRODUCERS = Path(__file__).resolve().parents[2] / "build" / "fuzz"


class _BudgetSpentError(Exception):
    """Raised by the fuzzed body once the target's time is up: hypothesis has no time budget."""


def _fuzz(name: str, strategy: st.SearchStrategy, check: Callable[[object], str]) -> dict:
    counts: Counter[str] = Counter()
    crashes: list[str] = []
    deadline = time.monotonic() + BUDGET_S

    @settings(
        max_examples=10**9,
        deadline=None,
        database=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(strategy)
    def run(example: object) -> None:
        if time.monotonic() > deadline:
            raise _BudgetSpentError
        try:
            counts[check(example)] += 1
        except Exception:
            counts["crash"] += 1
            REPRODUCERS.mkdir(parents=True, exist_ok=True)
            path = REPRODUCERS / f"{name}-{counts['crash']}.txt"
            path.write_text(f"{example!r}\n\n{traceback.format_exc()}")
            crashes.append(f"{path}: {traceback.format_exc(limit=-1).strip().splitlines()[-1]}")

    with pytest.raises(_BudgetSpentError):
        run()
    return {"target": name, "counts": counts, "crashes": crashes}


@pytest.mark.timeout(3 * BUDGET_S + 300)
def test_bench_fuzz(tmp_path):
    target = ImportTarget.build(tmp_path)
    results = [
        _fuzz(
            "importer",
            st.tuples(mutated_citygml(), st.booleans()),
            lambda ex: target.check(ex[0], replace=ex[1]),
        ),
        _fuzz(
            "bridge",
            st.tuples(st.just("text"), bridge_text())
            | st.tuples(st.just("binary"), bridge_binary())
            | st.tuples(st.just("push"), sensorlogger_body()),
            lambda ex: check_bridge(*ex),
        ),
        _fuzz("validation", validation_case(), lambda ex: check_validation(*ex)),
    ]
    print()
    print(f"fuzzing, hypothesis, {BUDGET_S:.0f} s per target (random seeds)")
    print("| target     | examples | accepted | clean errors | crashes |")
    print("|------------|----------|----------|--------------|---------|")
    for r in results:
        c = r["counts"]
        print(
            f"| {r['target']:<10} | {sum(c.values()):>8} | {c['ok']:>8} | {c['clean']:>12} "
            f"| {c['crash']:>7} |"
        )
    crashes = [line for r in results for line in r["crashes"]]
    for line in crashes:
        print("crash:", line)
    assert not crashes, f"{len(crashes)} crashes, reproducers in {REPRODUCERS}"
