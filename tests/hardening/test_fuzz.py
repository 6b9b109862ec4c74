"""Property-based fuzzing of the whole API against its own OpenAPI schema (schemathesis).

Every operation of ``/openapi.json`` gets generated requests, authenticated as an admin (so
the requests reach the views instead of stopping at 401/403), sent to the app in process
(ASGI) on a freshly migrated and seeded database of its own, once per backend: SQLite, and
PostgreSQL in a schema of its own (skipped when the server is down, failed under
``ROADLOAD_REQUIRE_SERVICES=1``). Each response must not be a 5xx and must match the schema's
response model for its status. Examples per operation are bounded (``ROADLOAD_FUZZ_EXAMPLES``,
default `DEFAULT_EXAMPLES`) and derandomized, so CI runs the same cases each time in about a
minute per backend; raise the variable locally to search further.

Sequences of calls (create, then read, change, delete what was created) are fuzzed by
``test_fuzz_stateful.py``.

Excluded: ``GET /campaigns/{id}/events`` (see `fuzzing.EXCLUDED_PATHS`).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, settings

from .fuzzing import EXCLUDED_PATHS, FuzzApp, Tally, fuzz_app

schemathesis = pytest.importorskip("schemathesis", reason="schemathesis is in the test extra")

DEFAULT_EXAMPLES = 12
EXAMPLES = int(os.environ.get("ROADLOAD_FUZZ_EXAMPLES", DEFAULT_EXAMPLES))


@pytest.fixture(scope="module")
def fuzzed(
    backend: str, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[FuzzApp, Tally]]:
    """A seeded app on a fresh database of ``backend``, and the tally of its fuzzing."""
    tally = Tally(context=backend)
    with fuzz_app(backend, tmp_path_factory.mktemp(f"fuzz-{backend}")) as fuzz:
        yield fuzz, tally
    tally.record()
    print(f"\n{tally.summary()}")


@pytest.fixture(scope="module")
def api_schema(fuzzed: tuple[FuzzApp, Tally]) -> Any:
    fuzz, _ = fuzzed
    config = schemathesis.Config.from_dict(
        {
            # Examples from the schema, then generated cases, valid and invalid ones; the
            # coverage phase (every boundary of every parameter) alone runs for minutes.
            "phases": {"coverage": {"enabled": True}},
            # No generated X-API-Key header (the other security scheme): it would take
            # precedence over the admin's token and stop the request at 401.
            "generation": {"mode": "all", "with-security-parameters": False},
        }
    )
    return schemathesis.openapi.from_asgi("/openapi.json", fuzz.app, config=config)


# The exclusion belongs to the lazy schema: `from_fixture` replaces the fixture's schema's own
# filters with these, so an `exclude` inside `api_schema` would be silently dropped.
schema = schemathesis.pytest.from_fixture("api_schema").exclude(path_regex=EXCLUDED_PATHS)


@schema.parametrize()  # type: ignore[untyped-decorator]
@settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=list(HealthCheck),
)
def test_api_conforms_to_its_schema(case: Any, fuzzed: tuple[FuzzApp, Tally]) -> None:
    fuzz, tally = fuzzed
    fuzz.keep_admin()
    try:
        response = case.call(headers=fuzz.headers)
    except Exception:
        tally.raised(case)
        raise
    tally.response(case, response.status_code)
    try:
        case.validate_response(
            response,
            checks=[
                schemathesis.checks.not_a_server_error,
                schemathesis.checks.response_schema_conformance,
            ],
        )
    except Exception:
        tally.mismatch(case, response.status_code)
        raise
