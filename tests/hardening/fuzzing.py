"""What the API fuzz tests share: a seeded app per backend, its admin, and the tally of results.

``test_fuzz.py`` fuzzes every operation on its own; ``test_fuzz_stateful.py`` chains operations
through the links schemathesis infers. Both build their app with `fuzz_app`, on a freshly
migrated and seeded database of the backend under test: a SQLite file in a temporary directory,
or a PostgreSQL schema of its own (``tests/service/conftest.py``'s `FreshDatabase`, dropped
afterwards), so no other test sees what the fuzzer wrote.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import update
from sqlalchemy.orm import Session

from roadload_service.app import create_app
from roadload_service.auth.models import Role, User
from roadload_service.auth.tokens import create_token
from roadload_service.db import create_db_engine
from roadload_service.migrations import upgrade
from roadload_service.seed import seed
from tests.service.api.conftest import _PASSWORD_HASH
from tests.service.conftest import FreshDatabase

from .figures import record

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

EXCLUDED_PATHS = r"/events$"
"""``GET /campaigns/{id}/events`` is a Server-Sent Events stream that by design stays open for up
to ``max_seconds`` (an hour) while its campaign is queued, and nothing here runs the campaigns
the fuzzer creates."""


@dataclass
class FuzzApp:
    """A seeded app of one backend, with an admin of its own."""

    app: Any
    backend: str
    admin_id: int
    token: str

    @property
    def headers(self) -> dict[str, str]:
        """Return the admin's ``Authorization`` header."""
        return {"Authorization": f"Bearer {self.token}"}

    def keep_admin(self) -> None:
        """Make the fuzzing admin an active admin again.

        The fuzzer may disable or demote any user, ours included (``PATCH /users/{id}`` with id
        1, 2 …), which also ends their tokens (the session epoch moves on); every case starts
        as an active admin whose token (signed at epoch 0) is valid, so it reaches the views.
        """
        with self.app.state.sessionmaker() as session:
            session.execute(
                update(User)
                .where(User.id == self.admin_id)
                .values(disabled=False, role=Role.ADMIN.value, session_epoch=0)
            )
            session.commit()


@contextmanager
def fuzz_app(backend: str, root: Path) -> Iterator[FuzzApp]:
    """Yield a seeded app on a fresh database of ``backend``; remove the database afterwards."""
    fresh = FreshDatabase(backend, root)
    try:
        app_settings = fresh.settings().model_copy(update=FUZZ_LIMITS)
        upgrade(app_settings)
        engine = create_db_engine(app_settings)
        try:
            with Session(engine, expire_on_commit=False) as session:
                seed(session, app_settings)
                admin = User(
                    username="fuzz-admin", password_hash=_PASSWORD_HASH, role=Role.ADMIN.value
                )
                session.add(admin)
                session.commit()
            app = create_app(app_settings, engine=engine)
            yield FuzzApp(app, backend, admin.id, create_token(app_settings, admin.id))
        finally:
            engine.dispose()
    finally:
        fresh.cleanup()


@dataclass
class Tally:
    """What a fuzzer sent and got on one backend, for the figures table."""

    context: str
    examples: int = 0
    server_errors: list[str] = field(default_factory=list)
    mismatches: list[str] = field(default_factory=list)

    def response(self, case: Any, status: int) -> None:
        """Count one response."""
        self.examples += 1
        if status >= 500:
            self.server_errors.append(f"{case.method} {case.formatted_path} -> {status}")

    def raised(self, case: Any) -> None:
        """Count a call the app answered by raising (Starlette answers 500, then re-raises)."""
        self.examples += 1
        self.server_errors.append(f"{case.method} {case.formatted_path} -> 500")

    def mismatch(self, case: Any, status: int) -> None:
        """Count a response that failed its checks though not a 5xx."""
        if status < 500:
            self.mismatches.append(f"{case.method} {case.formatted_path} -> {status}")

    def record(self) -> None:
        """Write the figure records: one per figure, combined over backends and phases."""
        record("fuzz examples run", self.examples, context=self.context)
        record("fuzz 5xx responses", len(self.server_errors), context=self.context)
        record("fuzz schema mismatches", len(self.mismatches), context=self.context)

    def summary(self) -> str:
        """Return a line for the test's output (``pytest -s``)."""
        return (
            f"fuzz {self.context}: {self.examples} requests, {len(self.server_errors)} 5xx, "
            f"{len(self.mismatches)} mismatches"
        )
