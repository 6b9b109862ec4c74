"""Fixtures of the API tests: the app on the migrated test database, users of every role.

The app runs on real databases (SQLite and PostgreSQL, the backends of
``tests/service/conftest.py``), on a database of its own per backend and session. Tests
create what they need with unique names instead of rolling back, because the app commits
through its own sessions.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import httpx
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import Engine
from sqlalchemy.orm import Session

from roadload_service.app import create_app
from roadload_service.auth.models import Role, User
from roadload_service.auth.tokens import create_token
from roadload_service.db import create_db_engine
from roadload_service.migrations import upgrade
from roadload_service.security import hash_password
from roadload_service.seed import seed
from roadload_service.settings import Settings

from ..conftest import FreshDatabase

PASSWORD = "correct horse battery"
PROBLEM = "application/problem+json"
# One argon2 hash for every test user: hashing is deliberately slow.
_PASSWORD_HASH = hash_password(PASSWORD)


class StrictClient(TestClient):
    """A test client that fails the test on any 5xx and on any error body not problem+json."""

    def request(self, method: str, url: httpx._types.URLTypes, **kwargs: Any) -> httpx.Response:  # type: ignore[override]
        response = super().request(method, url, **kwargs)
        assert response.status_code < 500 or url == "/readyz", (
            f"{method} {url} -> {response.status_code}: {response.text}"
        )
        if response.status_code >= 400:
            assert response.headers["content-type"].startswith(PROBLEM), (
                f"{method} {url} -> {response.status_code} as {response.headers['content-type']}"
            )
            body = response.json()
            assert body["status"] == response.status_code and body["detail"], body
            assert "Traceback" not in response.text
        return response


@dataclass
class Actor:
    """A test user and the headers authenticating as them."""

    user: User
    headers: dict[str, str]

    @property
    def id(self) -> int:
        return self.user.id


@pytest.fixture(scope="session")
def migrated_settings(backend: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Settings]:
    """A database of the API tests' own (overrides the shared one of tests/service).

    The app commits (seed data, users), which the data-layer tests, expecting an empty shared
    database, must not see.
    """
    fresh = FreshDatabase(backend, tmp_path_factory.mktemp(f"api-db-{backend}"))
    settings = fresh.settings()
    upgrade(settings)
    yield settings
    fresh.cleanup()


@pytest.fixture(scope="session")
def engine(migrated_settings: Settings) -> Iterator[Engine]:
    """Engine of the API tests' database (a fixture of its own, so its cache is too)."""
    eng = create_db_engine(migrated_settings)
    yield eng
    eng.dispose()


@pytest.fixture(scope="session")
def app(migrated_settings: Settings, engine: Engine) -> FastAPI:
    # The data directory exists in any real deployment (the embedded broker lives there).
    migrated_settings.data_dir.mkdir(parents=True, exist_ok=True)
    with Session(engine, expire_on_commit=False) as session:
        seed(session, migrated_settings)
    return create_app(migrated_settings, engine=engine)


@pytest.fixture(scope="session")
def settings(migrated_settings: Settings) -> Settings:
    return migrated_settings


@pytest.fixture
def client(app: FastAPI) -> Iterator[StrictClient]:
    # raise_server_exceptions: an unexpected exception fails the test with its traceback.
    with StrictClient(app) as test_client:
        yield test_client


def make_actor(engine: Engine, settings: Settings, role: Role, *, disabled: bool = False) -> Actor:
    with Session(engine, expire_on_commit=False) as session:
        user = User(
            username=f"{role.value}-{uuid.uuid4().hex[:10]}",
            password_hash=_PASSWORD_HASH,
            role=role.value,
            disabled=disabled,
        )
        session.add(user)
        session.commit()
    token = create_token(settings, user.id)
    return Actor(user=user, headers={"Authorization": f"Bearer {token}"})


@pytest.fixture
def viewer(engine: Engine, settings: Settings) -> Actor:
    return make_actor(engine, settings, Role.VIEWER)


@pytest.fixture
def engineer(engine: Engine, settings: Settings) -> Actor:
    return make_actor(engine, settings, Role.ENGINEER)


@pytest.fixture
def other_engineer(engine: Engine, settings: Settings) -> Actor:
    return make_actor(engine, settings, Role.ENGINEER)


@pytest.fixture
def admin(engine: Engine, settings: Settings) -> Actor:
    return make_actor(engine, settings, Role.ADMIN)


def assert_problem(response: httpx.Response, status: int, contains: str = "") -> dict[str, Any]:
    """Assert an error response's status, media type and (part of its) detail."""
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body: dict[str, Any] = response.json()
    assert body["status"] == status
    assert {"type", "title", "status", "detail"} <= body.keys()
    assert contains.lower() in body["detail"].lower(), body
    return body
