"""Fixtures of the job protocol tests: a migrated database per backend, brokers nobody reads.

The private Redis of the worker tests (`tests.worker.conftest.private_redis`) serves here too,
so nothing touches the shared Redis on 6379.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from roadload_service.db import session_factory
from tests.worker.conftest import PrivateRedis, private_redis

__all__ = ["private_redis"]


@pytest.fixture
def sessions(engine: Engine) -> Iterator[sessionmaker[Session]]:
    """Sessions of the migrated database that really commit (several may run at once)."""
    yield session_factory(engine)


@pytest.fixture
def sqla_broker(tmp_path: Path) -> str:
    """The URL of an embedded (kombu SQLAlchemy) broker of the test's own."""
    return f"sqla+sqlite:///{tmp_path / 'broker.sqlite'}"


_next_db = iter(range(1, 16))


@pytest.fixture
def redis_broker(private_redis: PrivateRedis) -> str:
    """The URL of a fresh database of the private Redis."""
    url = private_redis.url(next(_next_db))
    import redis

    redis.Redis.from_url(url).flushdb()
    return url
