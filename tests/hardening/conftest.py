"""Fixtures of the hardening tests: the API tests' app, database and users (both backends).

The limit tests build apps of their own on the same database with the limits they need
(`limited_app`), so no other suite ever meets a limit below its defaults.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest
from fastapi import FastAPI
from sqlalchemy import Engine

from roadload_service.app import create_app
from roadload_service.settings import Settings
from tests.service import conftest as service_conftest
from tests.service.api import conftest as api

# pytest finds fixtures by module globals: the backends and the API tests' fixtures.
backend = service_conftest.backend
migrated_settings = api.migrated_settings
engine = api.engine
app = api.app
settings = api.settings
client = api.client
engineer = api.engineer
other_engineer = api.other_engineer
admin = api.admin


@pytest.fixture
def limited_app(
    app: FastAPI, settings: Settings, engine: Engine
) -> Iterator[Callable[..., api.StrictClient]]:
    """Return a factory of clients of fresh apps with some limits changed.

    ``limited_app(login_rate_per_minute=3)`` is a client of a new app (another API process's
    worth of state) on the seeded test database; ``client_address="10.0.0.7"`` makes it
    connect from that address. The rate buckets live in that database, so they outlive an app:
    tests give their buckets keys of their own (a fresh address or user).
    """
    clients: list[api.StrictClient] = []

    def make(client_address: str | None = None, **limits: Any) -> api.StrictClient:
        changed = settings.model_copy(update=limits)
        extra: dict[str, Any] = {}
        if client_address is not None:
            extra["client"] = (client_address, 50000)
        test_client = api.StrictClient(create_app(changed, engine=engine), **extra)
        test_client.__enter__()
        clients.append(test_client)
        return test_client

    yield make
    for test_client in clients:
        test_client.__exit__(None, None, None)
