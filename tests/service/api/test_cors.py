"""Cross-origin access: none by default, exactly the configured origins otherwise.

Browsers enforce CORS from the response headers, so the tests read those headers: a page of
an allowed origin may call the API with a bearer token or API key; any other origin gets no
``Access-Control-Allow-Origin`` and so no readable response; credentials (the dashboard's
session cookie) are never allowed cross-origin.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError
from sqlalchemy import Engine

from roadload_service.app import create_app
from roadload_service.settings import Settings

from .conftest import Actor

ALLOWED = "https://portal.example.com"
OTHER = "https://evil.example.net"


@pytest.fixture
def cors_client(settings: Settings, engine: Engine) -> Iterator[TestClient]:
    app = create_app(settings.model_copy(update={"cors_origins": [ALLOWED]}), engine=engine)
    with TestClient(app) as client:
        yield client


def _preflight(client: TestClient, origin: str) -> dict[str, str]:
    response = client.options(
        "/api/v1/campaigns",
        headers={
            "Origin": origin,
            "Access-Control-Request-Method": "POST",
            "Access-Control-Request-Headers": "authorization, content-type, idempotency-key",
        },
    )
    return {"status": str(response.status_code), **response.headers}


def test_an_allowed_origin_may_call_with_a_token(cors_client: TestClient, admin: Actor) -> None:
    pre = _preflight(cors_client, ALLOWED)
    assert pre["status"] == "200"
    assert pre["access-control-allow-origin"] == ALLOWED
    assert "POST" in pre["access-control-allow-methods"]
    allowed_headers = pre["access-control-allow-headers"].lower()
    assert {"authorization", "content-type", "idempotency-key"} <= {
        h.strip() for h in allowed_headers.split(",")
    }
    assert "access-control-allow-credentials" not in pre
    got = cors_client.get("/api/v1/regions", headers={"Origin": ALLOWED, **admin.headers})
    assert got.status_code == 200
    assert got.headers["access-control-allow-origin"] == ALLOWED
    assert "location" in got.headers["access-control-expose-headers"].lower()
    assert "access-control-allow-credentials" not in got.headers


def test_another_origin_gets_no_cors_headers(cors_client: TestClient, admin: Actor) -> None:
    pre = _preflight(cors_client, OTHER)
    assert pre["status"] == "400"
    assert "access-control-allow-origin" not in pre
    got = cors_client.get("/api/v1/regions", headers={"Origin": OTHER, **admin.headers})
    assert "access-control-allow-origin" not in got.headers


def test_no_origin_is_allowed_by_default(settings: Settings, engine: Engine, admin: Actor) -> None:
    assert settings.cors_origins == []
    with TestClient(create_app(settings, engine=engine)) as client:
        got = client.get("/api/v1/regions", headers={"Origin": ALLOWED, **admin.headers})
        assert got.status_code == 200
        assert not any(k.startswith("access-control-") for k in got.headers)
        pre = _preflight(client, ALLOWED)
        assert "access-control-allow-origin" not in pre


@pytest.mark.parametrize(
    "origin", ["*", "https://portal.example.com/", "portal.example.com", "ftp://x.example"]
)
def test_a_wildcard_or_malformed_origin_is_refused_at_start(origin: str) -> None:
    with pytest.raises(ValidationError, match="is not an origin"):
        Settings(cors_origins=[origin])
