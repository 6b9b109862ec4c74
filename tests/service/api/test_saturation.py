"""A saturated server says so quickly: an exhausted connection pool answers 503 + Retry-After.

Each request needs a database connection (authentication reads the user). With every
connection of the pool held elsewhere, a request waits ``database_pool_timeout_s`` and then
gets a problem+json 503 naming the cause, instead of hanging for SQLAlchemy's default 30 s or
failing with a 500. Once a connection is free again the same request succeeds.
"""

from __future__ import annotations

import time

from fastapi.testclient import TestClient

from roadload_service.app import create_app
from roadload_service.db import create_db_engine
from roadload_service.settings import Settings

from .conftest import Actor, assert_problem

POOL_TIMEOUT_S = 0.3


def test_an_exhausted_pool_answers_503_with_retry_after(settings: Settings, admin: Actor) -> None:
    tight = settings.model_copy(
        update={
            "database_pool_size": 1,
            "database_max_overflow": 0,
            "database_pool_timeout_s": POOL_TIMEOUT_S,
        }
    )
    engine = create_db_engine(tight)
    assert engine.pool.timeout() == POOL_TIMEOUT_S  # type: ignore[attr-defined]
    try:
        app = create_app(tight, engine=engine)
        with TestClient(app, raise_server_exceptions=False) as client:
            assert client.get("/api/v1/regions", headers=admin.headers).status_code == 200
            held = engine.connect()  # the pool's only connection, taken elsewhere
            try:
                began = time.monotonic()
                response = client.get("/api/v1/regions", headers=admin.headers)
                waited_s = time.monotonic() - began
            finally:
                held.close()
            assert_problem(response, 503, "no database connection became free")
            assert response.headers["Retry-After"] == "1"
            # The configured wait, not SQLAlchemy's 30 s default (a loose bound: a check of
            # the setting being applied, not of speed).
            assert waited_s < 10 * POOL_TIMEOUT_S + 5
            assert client.get("/api/v1/regions", headers=admin.headers).status_code == 200
    finally:
        engine.dispose()


def test_pool_settings_reach_the_engine(settings: Settings) -> None:
    engine = create_db_engine(
        settings.model_copy(update={"database_pool_size": 3, "database_max_overflow": 2})
    )
    try:
        assert engine.pool.size() == 3  # type: ignore[attr-defined]
        assert engine.pool._max_overflow == 2  # type: ignore[attr-defined]
    finally:
        engine.dispose()
