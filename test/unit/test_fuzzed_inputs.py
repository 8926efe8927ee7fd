"""Small, deterministic fuzz runs of the bench's three targets (test/bench/bench_fuzz.py runs them
for minutes with random seeds): the CityGML importer on mutated samples into an existing
database, the bridge's message parser, the input validation layer."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cityar_testing.fuzz_inputs import (
    CITYGML_SAMPLES,
    ImportTarget,
    bridge_binary,
    bridge_text,
    check_bridge,
    check_validation,
    mutated_citygml,
    sensorlogger_body,
    validation_case,
)

DETERMINISTIC = settings(
    derandomize=True,
    max_examples=50,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@pytest.fixture(scope="module")
def import_target(tmp_path_factory: pytest.TempPathFactory) -> ImportTarget:
    # The two smallest samples: 50 imports stay within seconds.
    samples = tuple(sorted(CITYGML_SAMPLES, key=lambda p: p.stat().st_size)[:2])
    return ImportTarget.build(tmp_path_factory.mktemp("fuzz-import"), samples)


@settings(DETERMINISTIC, max_examples=40)
@given(st.data())
def test_a_mutated_citygml_file_imports_or_fails_cleanly_leaving_the_database(
    import_target: ImportTarget, data: st.DataObject
):
    samples = tuple(import_target.base)
    example = data.draw(mutated_citygml(samples))
    replace = data.draw(st.booleans())
    assert import_target.check(example, replace, samples) in ("ok", "clean")


@DETERMINISTIC
@given(
    st.tuples(st.just("text"), bridge_text())
    | st.tuples(st.just("binary"), bridge_binary())
    | st.tuples(st.just("push"), sensorlogger_body())
)
def test_any_bridge_message_gives_samples_or_the_protocol_error(example):
    assert check_bridge(*example) in ("ok", "clean")


@DETERMINISTIC
@given(validation_case())
def test_the_validation_layer_gives_a_verdict_on_any_message(case):
    assert check_validation(*case) == "ok"
