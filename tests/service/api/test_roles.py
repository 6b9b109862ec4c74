"""Every route of the app against the access table.

`ROLE_TABLE` maps each "METHOD path" to the least role that may call it. The first test fails
when a route has no entry (or an entry names no route): a new endpoint cannot ship without
stating who may call it. The second calls every route as every kind of caller (ids that do
not exist, empty bodies) and checks that callers below the minimum get 401/403 and callers
at or above it get past authorisation (any other status, never a 5xx). Routes in
`SIGNED_IN_ONLY` also refuse API keys of every scope (403): key management is a signed-in
write (issue, revoke) or read (list), never something a key does.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any, get_type_hints

import pytest
from fastapi import FastAPI
from sqlalchemy import Engine

from roadload_service.app import iter_routes
from roadload_service.auth.models import Role
from roadload_service.settings import Settings
from tests.hardening.figures import record

from .conftest import Actor, StrictClient, make_actor

ANONYMOUS, VIEWER, ENGINEER, ADMIN = 0, 1, 2, 3
V1 = "/api/v1"
LOGOUT = f"POST {V1}/auth/logout"

ROLE_TABLE: dict[str, int] = {
    "GET /openapi.json": ANONYMOUS,
    "GET /docs": ANONYMOUS,
    "GET /docs/oauth2-redirect": ANONYMOUS,
    "GET /redoc": ANONYMOUS,
    "GET /docs-assets/redoc.standalone.js": ANONYMOUS,
    "GET /healthz": ANONYMOUS,
    "GET /readyz": ANONYMOUS,
    # Admins, or Prometheus with ROADLOAD_METRICS_TOKEN (tests/service/test_metrics.py).
    "GET /metrics": ADMIN,
    # The dashboard's page and plotly.js (roadload_service.frontend): public static files; the
    # data behind them comes from the API routes below.
    "GET /": ANONYMOUS,
    "GET /static/vendor/plotly.min.js": ANONYMOUS,
    f"POST {V1}/auth/token": ANONYMOUS,
    f"POST {V1}/auth/session": ANONYMOUS,
    f"POST {V1}/auth/logout": VIEWER,
    f"GET {V1}/auth/session": VIEWER,
    f"GET {V1}/auth/me": VIEWER,
    f"GET {V1}/users": ADMIN,
    f"POST {V1}/users": ADMIN,
    f"GET {V1}/users/{{user_id}}": ADMIN,
    f"PATCH {V1}/users/{{user_id}}": ADMIN,
    # Key management: a signed-in write to issue or revoke, a signed-in read to list (see
    # SIGNED_IN_ONLY). A read key once minted a lasting write key and revoked its owner's.
    f"GET {V1}/api-keys": VIEWER,
    f"POST {V1}/api-keys": ENGINEER,
    f"GET {V1}/api-keys/{{key_id}}": VIEWER,
    f"DELETE {V1}/api-keys/{{key_id}}": ENGINEER,
    f"GET {V1}/audit": ADMIN,
    f"GET {V1}/jobs": ADMIN,
    # Its owner or an admin; another user's job is a 404 (tests/service/api/test_jobs.py).
    f"GET {V1}/jobs/{{job_id}}": VIEWER,
    f"GET {V1}/regions": VIEWER,
    f"POST {V1}/regions": ADMIN,
    f"GET {V1}/regions/{{region_id}}": VIEWER,
    f"GET {V1}/regions/{{region_id}}/versions": VIEWER,
    f"POST {V1}/regions/{{region_id}}/versions": ADMIN,
    f"GET {V1}/regions/{{region_id}}/versions/{{number}}": VIEWER,
    f"GET {V1}/regions/{{region_id}}/versions/{{a}}/diff/{{b}}": VIEWER,
    f"GET {V1}/regions/{{region_id}}/versions/{{number}}/export": VIEWER,
    f"POST {V1}/regions/{{region_id}}/versions/import": ADMIN,
    f"GET {V1}/regions/{{region_id}}/versions/{{number}}/survey": VIEWER,
    f"POST {V1}/regions/{{region_id}}/survey": ADMIN,
    f"GET {V1}/vehicles": VIEWER,
    f"POST {V1}/vehicles": ENGINEER,
    f"GET {V1}/vehicles/{{vehicle_id}}": VIEWER,
    f"PATCH {V1}/vehicles/{{vehicle_id}}": ENGINEER,
    f"DELETE {V1}/vehicles/{{vehicle_id}}": ENGINEER,
    f"POST {V1}/measurements": ENGINEER,
    f"GET {V1}/measurements": VIEWER,
    f"GET {V1}/measurements/{{measurement_id}}": VIEWER,
    f"DELETE {V1}/measurements/{{measurement_id}}": ENGINEER,
    # Road estimation (issue 4: roadload_service.estimations.views, measurements PATCH).
    f"PATCH {V1}/measurements/{{measurement_id}}": ENGINEER,
    # The raw channels before mapping (issue 15: roadload_service.measurements.views).
    f"GET {V1}/measurements/{{measurement_id}}/plots/raw": VIEWER,
    f"POST {V1}/estimations": ENGINEER,
    f"GET {V1}/estimations": VIEWER,
    f"GET {V1}/estimations/{{estimation_id}}": VIEWER,
    f"POST {V1}/estimations/{{estimation_id}}/cancel": ENGINEER,
    f"POST {V1}/estimations/{{estimation_id}}/accept": ENGINEER,
    f"GET {V1}/estimations/{{estimation_id}}/profile": VIEWER,
    f"GET {V1}/estimations/{{estimation_id}}/plots/psd": VIEWER,
    f"GET {V1}/estimations/{{estimation_id}}/plots/profile": VIEWER,
    f"POST {V1}/regions/{{region_id}}/versions/from-estimations": ADMIN,
    # Campaigns and comparisons (roadload_service.campaigns.views).
    f"POST {V1}/campaigns": ENGINEER,
    f"GET {V1}/campaigns": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}": VIEWER,
    f"DELETE {V1}/campaigns/{{campaign_id}}": ENGINEER,
    f"POST {V1}/campaigns/{{campaign_id}}/cancel": ENGINEER,
    f"POST {V1}/campaigns/{{campaign_id}}/variants": ENGINEER,
    f"GET {V1}/campaigns/{{campaign_id}}/events": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/plots/contributions": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/plots/convergence": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/plots/quantile": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/results": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/results.csv": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/customers": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/result.json.customers.bin": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/result.json.spectra.bin": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/plots/spectra": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/spectra.csv": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/plots/range-mean": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/range-mean.csv": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/summary": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/life": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/simulations": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/simulations.csv": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/simulations/{{s}}/situations/{{j}}/road.crg": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/simulations/{{s}}/situations/{{j}}/road.csv": VIEWER,
    f"POST {V1}/comparisons": ENGINEER,
    f"GET {V1}/comparisons": VIEWER,
    f"GET {V1}/comparisons/{{comparison_id}}": VIEWER,
    f"DELETE {V1}/comparisons/{{comparison_id}}": ENGINEER,
    f"GET {V1}/comparisons/{{comparison_id}}/plots/life": VIEWER,
    f"GET {V1}/comparisons/{{comparison_id}}/plots/quantile": VIEWER,
    # Sensitivity studies (issue 13: roadload_service.studies.views).
    f"POST {V1}/studies": ENGINEER,
    f"GET {V1}/studies": VIEWER,
    f"GET {V1}/studies/{{study_id}}": VIEWER,
    f"DELETE {V1}/studies/{{study_id}}": ENGINEER,
    f"POST {V1}/studies/{{study_id}}/cancel": ENGINEER,
    f"GET {V1}/studies/{{study_id}}/results": VIEWER,
    f"GET {V1}/studies/{{study_id}}/variants/{{index}}/results": VIEWER,
    f"GET {V1}/studies/{{study_id}}/variants/{{index}}/{{sidecar}}": VIEWER,
    f"GET {V1}/studies/{{study_id}}/plots/tornado": VIEWER,
    f"GET {V1}/studies/{{study_id}}/plots/quantile": VIEWER,
    # Proving-ground schedules (issue 14: roadload_service.schedules.views).
    f"POST {V1}/schedules": ENGINEER,
    f"GET {V1}/schedules": VIEWER,
    f"GET {V1}/schedules/{{schedule_id}}": VIEWER,
    f"DELETE {V1}/schedules/{{schedule_id}}": ENGINEER,
    f"POST {V1}/schedules/{{schedule_id}}/cancel": ENGINEER,
    f"GET {V1}/schedules/{{schedule_id}}/results": VIEWER,
    f"GET {V1}/schedules/{{schedule_id}}/plots/spectra": VIEWER,
    # Reports and their tables' CSVs (issue 15: roadload_service.reports.views).
    f"GET {V1}/campaigns/{{campaign_id}}/report.html": VIEWER,
    f"GET {V1}/campaigns/{{campaign_id}}/tables.zip": VIEWER,
    f"GET {V1}/comparisons/{{comparison_id}}/report.html": VIEWER,
    f"GET {V1}/comparisons/{{comparison_id}}/tables.zip": VIEWER,
    f"GET {V1}/studies/{{study_id}}/report.html": VIEWER,
    f"GET {V1}/studies/{{study_id}}/tables.zip": VIEWER,
    f"GET {V1}/schedules/{{schedule_id}}/report.html": VIEWER,
    f"GET {V1}/schedules/{{schedule_id}}/tables.zip": VIEWER,
}


SIGNED_IN_ONLY = frozenset(
    {
        f"GET {V1}/api-keys",
        f"POST {V1}/api-keys",
        f"GET {V1}/api-keys/{{key_id}}",
        f"DELETE {V1}/api-keys/{{key_id}}",
    }
)
"""Routes an API key may not call at any scope (403): only a session or bearer token."""


def _routes(app: FastAPI) -> set[str]:
    return {f"{r.method} {r.path}" for r in iter_routes(app)}


def test_every_route_has_an_entry(app: FastAPI) -> None:
    routes = _routes(app)
    missing = sorted(routes - ROLE_TABLE.keys())
    assert not missing, f"routes without an entry in ROLE_TABLE: {missing}"
    stale = sorted(ROLE_TABLE.keys() - routes)
    assert not stale, f"ROLE_TABLE entries naming no route: {stale}"


def _declared_signed_in(endpoint: Callable[..., Any] | None) -> bool:
    # The view's parameters as declared: Annotated[Principal, Depends(require_signed_in(...))].
    if endpoint is None:
        return False
    hints = get_type_hints(endpoint, include_extras=True)
    for hint in hints.values():
        for extra in getattr(hint, "__metadata__", ()):
            if getattr(getattr(extra, "dependency", None), "roadload_signed_in", False):
                return True
    return False


def test_signed_in_routes_are_declared_so(app: FastAPI) -> None:
    # The table and the views' declarations agree, so the calls below test what the code says.
    declared = {f"{r.method} {r.path}" for r in iter_routes(app) if _declared_signed_in(r.endpoint)}
    assert declared == SIGNED_IN_ONLY


def _callers(
    engine: Engine, settings: Settings, client: StrictClient
) -> list[tuple[str, int, dict[str, str]]]:
    viewer = make_actor(engine, settings, Role.VIEWER)
    engineer = make_actor(engine, settings, Role.ENGINEER)
    admin = make_actor(engine, settings, Role.ADMIN)

    def key(actor: Actor, scope: str) -> dict[str, str]:
        response = client.post(
            "/api/v1/api-keys", json={"name": scope, "scope": scope}, headers=actor.headers
        )
        assert response.status_code == 201, response.text
        return {"X-API-Key": response.json()["key"]}

    return [
        ("anonymous", ANONYMOUS, {}),
        ("viewer", VIEWER, viewer.headers),
        ("engineer", ENGINEER, engineer.headers),
        ("admin", ADMIN, admin.headers),
        # API keys act as their owner within their scope.
        ("admin read key", VIEWER, key(admin, "read")),
        ("admin write key", ENGINEER, key(admin, "write")),
        ("engineer write key", ENGINEER, key(engineer, "write")),
        ("engineer read key", VIEWER, key(engineer, "read")),
    ]


def test_routes_enforce_the_table(
    app: FastAPI, client: StrictClient, engine: Engine, settings: Settings, backend: str
) -> None:
    callers = _callers(engine, settings, client)
    failures = []
    # Signing out revokes the bearer tokens it is called with: that route goes last.
    order = sorted(ROLE_TABLE.items(), key=lambda item: (item[0] == LOGOUT, item[0]))
    for route, minimum in order:
        method, path = route.split(" ", 1)
        url = re.sub(r"\{[^}]+\}", "999999", path)
        for name, level, headers in callers:
            kwargs: dict[str, object] = {"headers": headers}
            if method in {"POST", "PATCH", "PUT"}:
                kwargs["json"] = {}
            response = client.request(method, url, **kwargs)  # type: ignore[arg-type]
            status = response.status_code
            by_key = "X-API-Key" in headers
            if by_key and route in SIGNED_IN_ONLY:
                if status != 403 or "API keys cannot" not in response.json()["detail"]:
                    failures.append(f"{route} as {name}: {status}, expected 403 (no keys)")
            elif level < minimum:
                expected = 401 if level == ANONYMOUS else 403
                if status != expected:
                    failures.append(f"{route} as {name}: {status}, expected {expected}")
            elif status in (401, 403):
                failures.append(f"{route} as {name}: {status} {response.text[:120]}")
    record("role × route cells checked", len(ROLE_TABLE) * len(callers), context=backend)
    assert not failures, "\n".join(failures)


@pytest.mark.parametrize("path", ["/healthz", "/readyz", "/docs", "/redoc", "/openapi.json"])
def test_public_routes(client: StrictClient, path: str) -> None:
    assert client.get(path).status_code == 200
