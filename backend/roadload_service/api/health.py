"""Liveness and readiness probes, outside ``/api/v1`` and without authentication."""

from __future__ import annotations

import sqlite3
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse
from sqlalchemy import Engine, text
from sqlalchemy.engine import make_url

from roadload_service.api.errors import problem_response
from roadload_service.settings import Settings

router = APIRouter(tags=["health"])

BROKER_TIMEOUT_S = 2.0
"""How long readiness waits for the broker before calling it unreachable."""


def _engine(request: Request) -> Engine:
    engine: Engine = request.app.state.engine
    return engine


def _settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


@router.get("/healthz", summary="Liveness: the process is up (no dependency is checked).")
def healthz() -> dict[str, str]:
    """Return ``{"status": "ok"}`` whenever the process can answer."""
    return {"status": "ok"}


def check_database(engine: Engine) -> str | None:
    """Return why the database is unreachable, or None when a ``SELECT 1`` works."""
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except Exception as exc:  # any failure means "not ready"; the reason goes to the body
        return f"database unreachable ({type(exc).__name__})"
    return None


def check_broker(url: str, timeout: float = BROKER_TIMEOUT_S) -> str | None:
    """Return why the Celery broker at ``url`` is unreachable, or None when it answers.

    ``redis://``/``rediss://``: a PING with a short timeout. ``sqla+sqlite://``: the broker's
    database file opens and answers a query. Other transports are not checked.
    """
    if url.startswith(("redis://", "rediss://")):
        try:
            import redis
        except ImportError:
            return "broker unreachable (the redis client is not installed)"
        try:
            client = redis.Redis.from_url(
                url, socket_timeout=timeout, socket_connect_timeout=timeout
            )
            try:
                client.ping()
            finally:
                client.close()
        except Exception as exc:  # connection refused, DNS, auth, timeout: all "not ready"
            return f"broker unreachable ({type(exc).__name__})"
        return None
    if url.startswith("sqla+"):
        inner = make_url(url.removeprefix("sqla+"))
        if inner.get_backend_name() != "sqlite":
            return None
        path = inner.database or ""
        try:
            # mode=rwc: kombu creates its tables on first use, so a file not yet written is
            # fine; a missing directory or an unwritable file is what fails.
            conn = sqlite3.connect(f"file:{path}?mode=rwc", uri=True, timeout=timeout)
            try:
                conn.execute("SELECT 1")
            finally:
                conn.close()
        except sqlite3.Error as exc:
            return f"broker database {path} cannot be opened ({exc})"
        return None
    return None


@router.get(
    "/readyz",
    summary="Readiness: the database and the broker are reachable.",
    responses={503: {"description": "What failed, as problem+json `checks`."}},
)
def readyz(
    engine: Annotated[Engine, Depends(_engine)],
    settings: Annotated[Settings, Depends(_settings)],
) -> Any:
    """Return 200 when both dependencies answer, else a 503 problem naming the failures."""
    checks = {"database": check_database(engine), "broker": check_broker(settings.broker_url)}
    failures = {name: why for name, why in checks.items() if why is not None}
    if failures:
        return problem_response(
            503,
            "; ".join(failures.values()),
            title="Not ready",
            checks={name: why or "ok" for name, why in checks.items()},
        )
    return JSONResponse({"status": "ok", "checks": {name: "ok" for name in checks}})
