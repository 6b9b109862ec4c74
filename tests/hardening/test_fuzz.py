"""Property-based fuzzing of the whole API against its own OpenAPI schema (schemathesis).

Every operation of ``/openapi.json`` gets generated requests, authenticated as an admin (so
the requests reach the views instead of stopping at 401/403), sent to the app in process
(ASGI) on a seeded SQLite database of its own. Each response must not be a 5xx and must match
the schema's response model for its status. Examples per operation are bounded
(``ROADLOAD_FUZZ_EXAMPLES``, default `DEFAULT_EXAMPLES`) and derandomized, so CI runs the same
cases each time in about a minute; raise the variable locally to search further.

Excluded: ``GET /campaigns/{id}/events``, a Server-Sent Events stream that by design stays
open for up to ``max_seconds`` (an hour) while its campaign is queued, and nothing here runs
the campaigns the fuzzer creates.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, settings
from sqlalchemy import update
from sqlalchemy.orm import Session

from roadload_service.app import create_app
from roadload_service.auth.models import Role, User
from roadload_service.auth.tokens import create_token
from roadload_service.db import create_db_engine
from roadload_service.migrations import upgrade
from roadload_service.seed import seed
from roadload_service.settings import Settings
from tests.service.api.conftest import _PASSWORD_HASH

from .figures import record

schemathesis = pytest.importorskip("schemathesis", reason="schemathesis is in the test extra")

DEFAULT_EXAMPLES = 12
EXAMPLES = int(os.environ.get("ROADLOAD_FUZZ_EXAMPLES", DEFAULT_EXAMPLES))
FUZZ_LIMITS: dict[str, Any] = {
    # The fuzzer submits hundreds of campaigns as one user, in a burst: the rate and
    # active-job limits would answer most of them with 429 and hide the views behind.
    "login_rate_per_minute": 0,
    "submit_rate_per_minute": 0,
    "max_active_jobs_per_user": 1_000_000,
    # Small campaigns keep a submission's chunk rows and broker messages few.
    "max_simulations_per_situation": 20,
    "max_virtual_customers": 5_000,
}


class Tally:
    """What the fuzzer sent and got, for the figures table."""

    examples = 0
    server_errors: list[str] = []  # noqa: RUF012 (a module-wide tally, on purpose)
    mismatches: list[str] = []  # noqa: RUF012


@pytest.fixture(scope="module")
def fuzz_app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, int, str]]:
    """A seeded app on a fresh SQLite database; its admin's id and bearer token."""
    data_dir: Path = tmp_path_factory.mktemp("fuzz")
    app_settings = Settings(data_dir=data_dir, **FUZZ_LIMITS)
    upgrade(app_settings)
    engine = create_db_engine(app_settings)
    with Session(engine, expire_on_commit=False) as session:
        seed(session, app_settings)
        admin = User(username="fuzz-admin", password_hash=_PASSWORD_HASH, role=Role.ADMIN.value)
        session.add(admin)
        session.commit()
    app = create_app(app_settings, engine=engine)
    yield app, admin.id, create_token(app_settings, admin.id)
    engine.dispose()
    record("fuzz examples run", Tally.examples, context="sqlite, in process")
    record("fuzz 5xx responses", len(Tally.server_errors), context="sqlite, in process")
    record("fuzz schema mismatches", len(Tally.mismatches), context="sqlite, in process")
    # Counted once each, should pytest ever set this fixture up again.
    Tally.examples = 0
    Tally.server_errors.clear()
    Tally.mismatches.clear()


@pytest.fixture(scope="module")
def api_schema(fuzz_app: tuple[Any, int, str]) -> Any:
    app, _, _ = fuzz_app
    config = schemathesis.Config.from_dict(
        {
            # Examples from the schema, then generated cases, valid and invalid ones; the
            # coverage phase (every boundary of every parameter) alone runs for minutes.
            "phases": {"coverage": {"enabled": True}},
            "generation": {"mode": "all"},
        }
    )
    loaded = schemathesis.openapi.from_asgi("/openapi.json", app, config=config)
    return loaded.exclude(path_regex=r"/events$")


schema = schemathesis.pytest.from_fixture("api_schema")


def _keep_admin(app: Any, admin_id: int) -> None:
    # The fuzzer may disable or demote any user, ours included (PATCH /users/{id} with id 1,
    # 2 …); every case starts as an active admin so it reaches the views.
    with app.state.sessionmaker() as session:
        session.execute(
            update(User).where(User.id == admin_id).values(disabled=False, role=Role.ADMIN.value)
        )
        session.commit()


@schema.parametrize()
@settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=list(HealthCheck),
)
def test_api_conforms_to_its_schema(case: Any, fuzz_app: tuple[Any, int, str]) -> None:
    app, admin_id, token = fuzz_app
    _keep_admin(app, admin_id)
    response = case.call(headers={"Authorization": f"Bearer {token}"})
    Tally.examples += 1
    label = f"{case.method} {case.formatted_path} -> {response.status_code}"
    if response.status_code >= 500:
        Tally.server_errors.append(label)
    try:
        case.validate_response(
            response,
            checks=[
                schemathesis.checks.not_a_server_error,
                schemathesis.checks.response_schema_conformance,
            ],
        )
    except Exception:
        if response.status_code < 500:
            Tally.mismatches.append(label)
        raise
