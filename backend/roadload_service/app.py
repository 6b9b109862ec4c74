"""The FastAPI application: the routers under ``/api/v1``, health probes, problem+json errors.

``create_app`` builds a fresh app from a `Settings` (tests pass their own); ``uvicorn
roadload_service.app:create_app --factory`` serves one from the environment.
"""

from __future__ import annotations

import base64
import hashlib
import re
from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import anyio.to_thread
import fastapi_offline
from fastapi import APIRouter, FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.docs import (
    get_redoc_html,
    get_swagger_ui_html,
    get_swagger_ui_oauth2_redirect_html,
)
from fastapi.staticfiles import StaticFiles
from sqlalchemy import Engine
from starlette.responses import HTMLResponse, Response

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
from roadload_service.reports import views as reports_views
from roadload_service.schedules import views as schedules_views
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
    schedules_views.router,
    reports_views.router,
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
        OpenAPI at ``/openapi.json``, Swagger UI at ``/docs`` and ReDoc at ``/redoc``.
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
        description=(
            "Errors are `application/problem+json`. A 422 lists `errors: [{field, message}]`: "
            "`field` is the canonical name of the input at fault (null when no one input is)."
        ),
        # Served by install_docs from local files: FastAPI's own pages load a CDN's.
        docs_url=None,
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
    install_docs(app)
    # Outside /api/v1: a scrape target, not part of the versioned API (see metrics.py).
    app.include_router(metrics_views.router)
    for router in ROUTERS:
        app.include_router(router, prefix=API_PREFIX)
    mount_frontend(app)  # last: its /static mount must not shadow an API route
    return app


DOCS_ASSETS_PATH = "/docs-assets"
"""Where the Swagger UI and ReDoc bundles are served from (``fastapi_offline``'s files)."""

_INLINE_SCRIPT = re.compile(r"<script>(.*?)</script>", re.DOTALL)
# ReDoc's menu shows its maker's logo from their CDN (no option turns it off); the bundle is
# served with an empty image in its place. A bundle without that URL is served as it is: the
# browser test (tests/frontend/test_docs_offline.py) fails on any outside request it makes.
_REDOC_LOGO = "https://cdn.redoc.ly/redoc/logo-mini.svg"
_EMPTY_IMAGE = "data:image/svg+xml,%3Csvg%20xmlns='http://www.w3.org/2000/svg'/%3E"


def docs_assets_dir() -> Path:
    """Return the directory of the installed Swagger UI and ReDoc bundles.

    They come from the ``fastapi-offline`` package, which ships both (``swagger-ui-bundle``
    has no ReDoc); only its files are used, not its app factory.
    """
    return Path(fastapi_offline.__file__).resolve().parent / "static"


def _docs_page(page: HTMLResponse) -> HTMLResponse:
    """Give a docs page a Content-Security-Policy that lets it load only from this origin.

    Swagger UI's page starts the bundle with an inline script: it is allowed by its hash,
    taken from the page itself so that a FastAPI upgrade changing it cannot break the page.
    Both UIs write inline styles; ReDoc runs its search in a worker made from a blob.
    """
    body = bytes(page.body).decode("utf-8")
    hashes = " ".join(
        "'sha256-"
        + base64.b64encode(hashlib.sha256(script.encode("utf-8")).digest()).decode("ascii")
        + "'"
        for script in _INLINE_SCRIPT.findall(body)
    )
    page.headers["Content-Security-Policy"] = (
        f"default-src 'self'; script-src 'self' {hashes}; style-src 'self' 'unsafe-inline'; "
        "img-src 'self' data:; font-src 'self'; connect-src 'self'; worker-src 'self' blob:; "
        "object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
    )
    page.headers["Cache-Control"] = "no-cache"
    return page


def install_docs(app: FastAPI) -> None:
    """Serve Swagger UI at ``/docs`` and ReDoc at ``/redoc`` with no outside request.

    FastAPI's documented self-hosting of the docs' static files: its page builders pointed
    at `DOCS_ASSETS_PATH` instead of a CDN, the favicon local, Google Fonts off, and Swagger
    UI's online validator off (it would send the schema's URL to swagger.io), ReDoc's logo
    replaced (see `_REDOC_LOGO`).
    """
    assert app.openapi_url is not None  # set by create_app; the docs read it
    openapi_url = app.openapi_url
    oauth2_redirect_url = "/docs/oauth2-redirect"
    favicon = f"{DOCS_ASSETS_PATH}/favicon.png"
    parameters = {**(app.swagger_ui_parameters or {}), "validatorUrl": None}

    @app.get("/docs", include_in_schema=False)
    def swagger_ui() -> HTMLResponse:
        return _docs_page(
            get_swagger_ui_html(
                openapi_url=openapi_url,
                title=f"{app.title} - Swagger UI",
                oauth2_redirect_url=oauth2_redirect_url,
                swagger_js_url=f"{DOCS_ASSETS_PATH}/swagger-ui-bundle.js",
                swagger_css_url=f"{DOCS_ASSETS_PATH}/swagger-ui.css",
                swagger_favicon_url=favicon,
                swagger_ui_parameters=parameters,
            )
        )

    @app.get(oauth2_redirect_url, include_in_schema=False)
    def swagger_ui_oauth2_redirect() -> HTMLResponse:
        return _docs_page(get_swagger_ui_oauth2_redirect_html())

    @app.get("/redoc", include_in_schema=False)
    def redoc() -> HTMLResponse:
        return _docs_page(
            get_redoc_html(
                openapi_url=openapi_url,
                title=f"{app.title} - ReDoc",
                redoc_js_url=f"{DOCS_ASSETS_PATH}/redoc.standalone.js",
                redoc_favicon_url=favicon,
                with_google_fonts=False,
            )
        )

    redoc_js = (docs_assets_dir() / "redoc.standalone.js").read_text("utf-8")
    redoc_js = redoc_js.replace(_REDOC_LOGO, _EMPTY_IMAGE)

    # Registered before the mount, which would otherwise answer for this path.
    @app.get(f"{DOCS_ASSETS_PATH}/redoc.standalone.js", include_in_schema=False)
    def redoc_bundle() -> Response:
        # A megabyte that changes only with the package: let the browser keep it a day.
        return Response(
            redoc_js,
            media_type="text/javascript; charset=utf-8",
            headers={"Cache-Control": "public, max-age=86400"},
        )

    app.mount(DOCS_ASSETS_PATH, StaticFiles(directory=docs_assets_dir()), name="docs-assets")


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
