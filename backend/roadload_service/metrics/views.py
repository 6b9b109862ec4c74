"""``GET /metrics``: the Prometheus scrape target of the API (admins, or the scrape token)."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import APIRouter, Depends, Request, Response

from roadload_service.api.deps import SessionDep, SettingsDep
from roadload_service.api.errors import ProblemError
from roadload_service.auth.deps import current_principal
from roadload_service.metrics.database import CONTENT_TYPE, exposition


def _metrics_reader(request: Request, session: SessionDep, settings: SettingsDep) -> None:
    """Admit the configured scrape token, or an admin's credentials; 401/403 otherwise."""
    token = settings.metrics_token
    scheme, _, credentials = request.headers.get("Authorization", "").partition(" ")
    if token is not None and scheme.lower() == "bearer":
        if hmac.compare_digest(credentials.strip().encode(), token.get_secret_value().encode()):
            return
    principal = current_principal(request, session, settings)
    if not principal.is_admin:
        raise ProblemError(
            403, "metrics are for admins and for the scrape token (ROADLOAD_METRICS_TOKEN)"
        )


router = APIRouter(tags=["admin"])


@router.get(
    "/metrics",
    response_class=Response,
    summary="Prometheus metrics: job queues, attempts, resends, durations (admin or token).",
    responses={200: {"content": {CONTENT_TYPE: {}}}},
)
def get_metrics(
    _: Annotated[None, Depends(_metrics_reader)], session: SessionDep, settings: SettingsDep
) -> Response:
    """Return the metrics in Prometheus' text format."""
    return Response(exposition(session, settings), media_type=CONTENT_TYPE)
