from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi import FastAPI
from sqlalchemy import Engine

from roadload_service.api.health import check_broker
from roadload_service.app import create_app
from roadload_service.settings import Settings

from .conftest import StrictClient, assert_problem


@pytest.fixture
def client_with_broker(
    request: pytest.FixtureRequest, settings: Settings, engine: Engine
) -> Iterator[StrictClient]:
    app: FastAPI = create_app(
        settings.model_copy(update={"broker_url": request.param}), engine=engine
    )
    with StrictClient(app) as client:
        yield client


@pytest.mark.parametrize(
    "client_with_broker",
    ["redis://127.0.0.1:1/0", "sqla+sqlite:////nonexistent-dir/roadload/broker.sqlite"],
    indirect=True,
)
def test_readyz_names_a_dead_broker(client_with_broker: StrictClient) -> None:
    response = client_with_broker.get("/readyz")
    body = assert_problem(response, 503, "broker")
    assert body["checks"]["database"] == "ok"
    assert body["checks"]["broker"] != "ok"
    # Liveness does not depend on the broker.
    assert client_with_broker.get("/healthz").status_code == 200


def test_redis_ping_is_short() -> None:
    import time

    start = time.monotonic()
    assert check_broker("redis://10.255.255.1:6379/0", timeout=0.3) is not None
    assert time.monotonic() - start < 3


def test_readyz_names_a_dead_database(tmp_path: object) -> None:
    from sqlalchemy import create_engine

    settings = Settings(data_dir=str(tmp_path))
    dead = create_engine("postgresql+psycopg://nobody@127.0.0.1:1/none")
    app = create_app(settings, engine=dead)
    with StrictClient(app) as client:
        body = assert_problem(client.get("/readyz"), 503, "database")
        assert body["checks"]["broker"] == "ok"
    dead.dispose()
