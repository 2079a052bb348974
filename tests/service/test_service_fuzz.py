"""schemathesis over the whole OpenAPI of a real server on loopback: generated requests,
valid by the schema and not, to every operation; no answer may be a server error (5xx).
Bounded (a few examples per operation and mode, derandomised) so that it runs in well
under a minute."""

from __future__ import annotations

import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis.generation import GenerationMode
from serverproc import Server

EXAMPLES = 5  # per operation and generation mode


def _fuzz(op: object, mode: GenerationMode, base_url: str, failures: list[str],
          calls: list[int]) -> None:
    @settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(case=op.as_strategy(generation_mode=mode))  # type: ignore[attr-defined]
    def run(case: schemathesis.Case) -> None:
        response = case.call(base_url=base_url, timeout=60)
        calls[0] += 1
        if response.status_code >= 500:
            failures.append(f"{case.operation.label} ({mode.value}): {response.status_code} "
                            f"{response.text[:300]}")

    try:
        run()
    except Unsatisfiable:  # no invalid request exists (an operation without inputs)
        assert mode is GenerationMode.NEGATIVE


def test_no_operation_of_the_openapi_answers_a_server_error(server: Server) -> None:
    schema = schemathesis.openapi.from_url(f"{server.url}/openapi.json", timeout=30)
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 15  # the vgiga routes, health, metrics and OIP v2
    failures: list[str] = []
    calls = [0]
    for op in operations:
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            _fuzz(op, mode, server.url, failures, calls)
    assert calls[0] > 2 * len(operations)
    assert not failures, "\n".join(failures[:10])
    assert server.alive()
