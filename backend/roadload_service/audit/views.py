"""The audit log, for admins."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends

from roadload_service.api.deps import PageDep, SessionDep, paginated
from roadload_service.api.errors import ProblemError
from roadload_service.audit import service
from roadload_service.audit.filters import AuditFilters
from roadload_service.audit.schemas import AuditEntryOut, AuditList
from roadload_service.auth.deps import Admin

router = APIRouter(tags=["admin"])


@router.get(
    "/audit",
    response_model=AuditList,
    summary="The audit log, newest first, filtered by actor, object, action and time (admin).",
)
def list_audit(
    principal: Admin,
    session: SessionDep,
    filters: Annotated[AuditFilters, Depends()],
    page: PageDep,
) -> dict[str, object]:
    """Return a page of matching entries."""
    for name, value in (("since", filters.since), ("until", filters.until)):
        if value is not None and value.tzinfo is None:
            raise ProblemError(422, f"query.{name}: must include a time zone (e.g. Z)")
    rows, total = service.list_entries(session, filters, limit=page.limit, offset=page.offset)
    return paginated([AuditEntryOut.model_validate(r) for r in rows], total, page)
