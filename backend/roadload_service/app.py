"""The FastAPI application: the routers under ``/api/v1``, health probes, problem+json errors.

``create_app`` builds a fresh app from a `Settings` (tests pass their own); ``uvicorn
roadload_service.app:create_app --factory`` serves one from the environment.
"""

from __future__ import annotations

import importlib
import importlib.util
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
from roadload_service.api.idempotency import install_idempotency
from roadload_service.api.limits import install_limits
from roadload_service.api.timing import ServerTimingMiddleware
from roadload_service.db import create_db_engine, read_only, session_factory
from roadload_service.frontend import mount_frontend
from roadload_service.settings import Settings, get_settings

API_PREFIX = "/api/v1"

ROUTERS: list[str] = [
    "roadload_service.auth.views:router",
    "roadload_service.auth.admin_views:router",
    "roadload_service.audit.views:router",
    "roadload_service.datasets.views:router",
    "roadload_service.vehicles.views:router",
    "roadload_service.measurements.views:router",
    "roadload_service.campaigns.views:router",
    "roadload_service.jobs.views:router",
    "roadload_service.estimations.views:router",
]
"""Routers included under `API_PREFIX`, as ``"module:attribute"``, in this order."""

OPTIONAL_ROUTERS: frozenset[str] = frozenset(
    {"roadload_service.campaigns.views:router", "roadload_service.jobs.views:router"}
)
"""Routers skipped while their module does not exist yet, so a domain's views land on their own
schedule. Any other missing router, and any module that fails to import, is an error."""


def _load_router(spec: str) -> APIRouter | None:
    module_name, _, attribute = spec.partition(":")
    try:
        found = importlib.util.find_spec(module_name)
    except ModuleNotFoundError:  # the parent package is missing
        found = None
    if found is None:
        if spec in OPTIONAL_ROUTERS:
            return None
        raise ModuleNotFoundError(f"router module {module_name} not found")
    router = getattr(importlib.import_module(module_name), attribute or "router")
    if not isinstance(router, APIRouter):
        raise TypeError(f"{spec} is not a fastapi.APIRouter")
    return router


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
    from roadload_service.api.health import router as health_router

    settings = settings if settings is not None else get_settings()
    own_engine = engine is None
    engine = engine if engine is not None else create_db_engine(settings)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        # The sync views run in AnyIO's default thread pool (40 threads); see
        # Settings.api_threads for why this process uses fewer.
        anyio.to_thread.current_default_thread_limiter().total_tokens = settings.api_threads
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
    app.add_middleware(BodyLimitMiddleware, exempt=_streams_its_body)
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
    for spec in ROUTERS:
        router = _load_router(spec)
        if router is not None:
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
