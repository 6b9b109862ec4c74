"""Fixtures of the service tests: real SQLite and PostgreSQL databases.

Every database test runs on both backends. PostgreSQL tests use a schema of their own (dropped
afterwards) in the database of ``ROADLOAD_TEST_POSTGRES_URL``; when that server is unreachable
they are skipped, or fail when ``ROADLOAD_REQUIRE_SERVICES=1`` (CI).
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Iterator
from functools import cache
from pathlib import Path

import pytest
from sqlalchemy import Engine, create_engine, text
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session

from roadload_service.db import create_db_engine
from roadload_service.migrations import upgrade
from roadload_service.settings import Settings

POSTGRES_URL = os.environ.get(
    "ROADLOAD_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
BACKENDS = ["sqlite", "postgresql"]


@cache
def _postgres_problem() -> str | None:
    engine = create_engine(POSTGRES_URL, connect_args={"connect_timeout": 3})
    try:
        with engine.connect() as conn:
            conn.execute(text("select 1"))
    except Exception as exc:  # any failure to connect means "no server here"
        return f"PostgreSQL at {POSTGRES_URL} unreachable: {type(exc).__name__}: {exc}"
    finally:
        engine.dispose()
    return None


def _require_postgres() -> None:
    problem = _postgres_problem()
    if problem is None:
        return
    if os.environ.get("ROADLOAD_REQUIRE_SERVICES") == "1":
        pytest.fail(f"{problem} (ROADLOAD_REQUIRE_SERVICES=1)")
    pytest.skip(problem)


def _admin_engine() -> Engine:
    return create_engine(POSTGRES_URL)


class FreshDatabase:
    """Hands out empty databases of one backend and removes them afterwards."""

    def __init__(self, backend: str, root: Path) -> None:
        self.backend = backend
        self.root = root
        self.schemas: list[str] = []

    def settings(self) -> Settings:
        """Return settings naming a new, empty database (and a new data directory)."""
        name = f"rl_test_{uuid.uuid4().hex[:12]}"
        data_dir = self.root / name
        if self.backend == "sqlite":
            return Settings(data_dir=data_dir)
        _require_postgres()
        engine = _admin_engine()
        with engine.begin() as conn:
            conn.execute(text(f'CREATE SCHEMA "{name}"'))
        engine.dispose()
        self.schemas.append(name)
        # The schema is selected per connection through libpq's options, so migrations, the
        # app engine and reflection all see only this schema.
        url = make_url(POSTGRES_URL).update_query_dict({"options": f"-csearch_path={name}"})
        return Settings(data_dir=data_dir, database_url=url.render_as_string(hide_password=False))

    def cleanup(self) -> None:
        """Drop the PostgreSQL schemas handed out (SQLite files go with the tmp directory)."""
        if not self.schemas:
            return
        engine = _admin_engine()
        with engine.begin() as conn:
            for name in self.schemas:
                conn.execute(text(f'DROP SCHEMA IF EXISTS "{name}" CASCADE'))
        engine.dispose()
        self.schemas.clear()


@pytest.fixture(scope="session", params=BACKENDS)
def backend(request: pytest.FixtureRequest) -> str:
    """Name of the database backend under test."""
    name: str = request.param
    if name == "postgresql":
        _require_postgres()
    return name


@pytest.fixture
def fresh_db(backend: str, tmp_path: Path) -> Iterator[Callable[[], Settings]]:
    """Factory of empty databases (not migrated), removed after the test."""
    fresh = FreshDatabase(backend, tmp_path)
    yield fresh.settings
    fresh.cleanup()


@pytest.fixture(scope="session")
def migrated_settings(backend: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Settings]:
    """Settings of a database migrated to head once per backend and session."""
    fresh = FreshDatabase(backend, tmp_path_factory.mktemp(f"db-{backend}"))
    settings = fresh.settings()
    upgrade(settings)
    yield settings
    fresh.cleanup()


@pytest.fixture(scope="session")
def engine(migrated_settings: Settings) -> Iterator[Engine]:
    """Engine of the migrated database."""
    eng = create_db_engine(migrated_settings)
    yield eng
    eng.dispose()


@pytest.fixture
def session(engine: Engine) -> Iterator[Session]:
    """A session whose work is rolled back after the test.

    The session runs inside an outer transaction and turns its own commits into savepoints
    (SQLAlchemy's "join into an external transaction" recipe), so tests may commit.
    """
    with engine.connect() as conn:
        outer = conn.begin()
        sess = Session(bind=conn, join_transaction_mode="create_savepoint", expire_on_commit=False)
        try:
            yield sess
        finally:
            sess.close()
            outer.rollback()
