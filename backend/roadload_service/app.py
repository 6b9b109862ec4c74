"""The FastAPI application: the routers under ``/api/v1``, health probes, problem+json errors.

``create_app`` builds a fresh app from a `Settings` (tests pass their own); ``uvicorn
roadload_service.app:create_app --factory`` serves one from the environment.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Any

import anyio.to_thread
from fastapi import APIRouter, FastAPI
from fastapi.middleware.cors import CORSMiddleware
from sqlalchemy import Engine

from roadload_service.api.bodies import BodyLimitMiddleware
from roadload_service.api.errors import install_problem_handlers
from roadload_service.api.health import router as health_router
from roadload_service.api.idempotency import install_idempotency
from roadload_service.api.limits import install_limits
from roadload_service.api.timing import ServerTimingMiddleware
from roadload_service.audit import views as audit_views
from roadload_service.auth import admin_views as auth_admin_views
from roadload_service.auth import deps as auth_deps
from roadload_service.auth import views as auth_views
from roadload_service.campaigns import customer_views
from roadload_service.campaigns import views as campaigns_views
from roadload_service.datasets import views as datasets_views
from roadload_service.db import create_db_engine, read_only, session_factory
from roadload_service.estimations import views as estimations_views
from roadload_service.frontend import mount_frontend
from roadload_service.jobs import views as jobs_views
from roadload_service.measurements import sandbox
from roadload_service.measurements import views as measurements_views
from roadload_service.metrics import views as metrics_views
from roadload_service.settings import Settings, get_settings
from roadload_service.studies import views as studies_views
from roadload_service.vehicles import views as vehicles_views

API_PREFIX = "/api/v1"

ROUTERS: tuple[APIRouter, ...] = (
    auth_views.router,
    auth_admin_views.router,
    audit_views.router,
    datasets_views.router,
    vehicles_views.router,
    measurements_views.router,
    customer_views.router,
    campaigns_views.router,
    jobs_views.router,
    estimations_views.router,
    estimations_views.regions_router,
    studies_views.router,
)
"""Routers included under `API_PREFIX`, in this order."""


STREAMED_UPLOADS: frozenset[tuple[str, str]] = frozenset({("POST", f"{API_PREFIX}/measurements")})
"""Routes that stream and cap their bodies themselves, exempt from the general body cap."""


def _streams_its_body(method: str, path: str) -> bool:
    return (method, path.rstrip("/")) in STREAMED_UPLOADS


def create_app(settings: Settings | None = None, *, engine: Engine | None = None) -> FastAPI:
    """Build the application.

    Parameters
    ----------
    settings : Settings, optional
        Defaults to `roadload_service.settings.get_settings` (the environment).
    engine : sqlalchemy.Engine, optional
        An engine to share (tests); by default one is created from ``settings.database_url``
        and disposed of at shutdown.

    Returns
    -------
    fastapi.FastAPI
        With ``app.state.settings``, ``app.state.engine``, ``app.state.sessionmaker`` and
        ``app.state.read_sessionmaker`` (for requests that only read);
        OpenAPI at ``/openapi.json`` and ``/docs``.
    """
    settings = settings if settings is not None else get_settings()
    own_engine = engine is None
    engine = engine if engine is not None else create_db_engine(settings)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        # The sync views run in AnyIO's default thread pool (40 threads); see
        # Settings.api_threads for why this process uses fewer.
        anyio.to_thread.current_default_thread_limiter().total_tokens = settings.api_threads
        # An upload's parser process is started ahead of the first upload (a second's imports).
        sandbox.get_pool().prestart()
        yield
        if own_engine:  # a shared engine belongs to whoever passed it
            engine.dispose()

    app = FastAPI(
        lifespan=lifespan,
        title="roadload",
        version="1",
        summary="Road-load datasets, vehicles, measurements and usage-based campaigns.",
        docs_url="/docs",
        openapi_url="/openapi.json",
        redoc_url=None,
    )
    app.add_middleware(
        BodyLimitMiddleware, authenticate=auth_deps.authenticate, exempt=_streams_its_body
    )
    # Outside every other middleware but CORS: the time it reports covers all of them.
    app.add_middleware(ServerTimingMiddleware)
    if settings.cors_origins:
        # Added last, so outermost: a preflight is answered before any other middleware.
        # Credentials stay off: a page of another origin may send a bearer token or an API
        # key it holds, never ride on the dashboard's session cookie.
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_credentials=False,
            allow_methods=["GET", "HEAD", "POST", "PATCH", "DELETE"],
            allow_headers=["Authorization", "X-API-Key", "Content-Type", "Idempotency-Key"],
            expose_headers=["Location", "Retry-After", "Content-Disposition", "Server-Timing"],
            max_age=600,
        )
    app.state.settings = settings
    app.state.engine = engine
    app.state.sessionmaker = session_factory(engine)
    # GET and HEAD requests only read: on SQLite their transactions stay deferred (db.py).
    app.state.read_sessionmaker = session_factory(read_only(engine))
    install_problem_handlers(app)
    install_idempotency(app)
    install_limits(app, settings)
    app.include_router(health_router)
    # Outside /api/v1: a scrape target, not part of the versioned API (see metrics.py).
    app.include_router(metrics_views.router)
    for router in ROUTERS:
        app.include_router(router, prefix=API_PREFIX)
    mount_frontend(app)  # last: its /static mount must not shadow an API route
    return app


@dataclass(frozen=True)
class RouteInfo:
    """One method of one route of an app, as `iter_routes` lists it."""

    method: str
    path: str
    endpoint: Callable[..., Any] | None


def iter_routes(app: FastAPI) -> Iterator[RouteInfo]:
    """List every (method, path) the app serves, routers included.

    ``app.routes`` holds included routers as single entries (FastAPI ≥ 0.16x); this flattens
    them, so a test can hold every route to an access table.
    """
    stack: list[Any] = list(app.routes)
    while stack:
        route = stack.pop(0)
        contexts = getattr(route, "effective_route_contexts", None)
        if contexts is not None:
            stack[:0] = list(contexts())
            continue
        methods = getattr(route, "methods", None) or set()
        for method in sorted(methods - {"HEAD"}):
            yield RouteInfo(method, str(route.path), getattr(route, "endpoint", None))
