"""Schemathesis against the OpenAPI document, in-process over ASGI: no 5xx, responses match
their documented schemas and status codes (errors included).

The operations are driven with hypothesis directly (schemathesis' pytest plugin does not load
under pytest 9 yet)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode, checks
from service_helpers import EXPERIMENT, Env, make_env, make_settings

CHECKS = [checks.not_a_server_error, checks.response_schema_conformance, checks.content_type_conformance,
          checks.status_code_conformance]


@pytest.fixture(scope="module")
def fuzz_env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Env]:
    db = Path(tmp_path_factory.mktemp("fuzz")) / "igbt.db"
    env = make_env(make_settings(f"sqlite:///{db}", max_measurements_per_request=50, max_body_bytes=100_000,
                                 long_poll_max_seconds=0.0))
    env.post("/experiments", EXPERIMENT)
    env.post("/experiments/AV1/measurements", {"measurements": [{"t": 1.0, "output": "c_S", "value": 26.0}]})
    yield env
    env.app.state.engine.dispose()


def _operations(env: Env) -> list[Any]:
    schema = schemathesis.openapi.from_asgi("/openapi.json", env.app)
    return [result.ok() for result in schema.get_all_operations()]


def test_every_operation_survives_fuzzing(fuzz_env: Env) -> None:
    headers = fuzz_env.h("admin")
    operations = _operations(fuzz_env)
    assert len(operations) >= 14
    modes = (GenerationMode.POSITIVE, GenerationMode.NEGATIVE)
    for op, mode in [(op, mode) for op in operations for mode in modes]:

        @given(case=op.as_strategy(generation_mode=mode))
        @settings(max_examples=30, deadline=None, derandomize=True, database=None,
                  suppress_health_check=list(HealthCheck))
        def run(case: Any) -> None:
            case.call_and_validate(headers=headers, checks=CHECKS)

        try:
            run()
        except Unsatisfiable:
            assert mode is GenerationMode.NEGATIVE  # nothing to get wrong in, e.g., GET /healthz
    requests = fuzz_env.client.get("/metrics").text
    total = sum(float(line.rsplit(" ", 1)[1]) for line in requests.splitlines()
                if line.startswith("igbt_http_requests_total{"))
    assert total > 20 * len(operations)
