"""The audit log, for admins."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from fastapi import APIRouter, Query

from roadload_service.api.deps import PageDep, SessionDep, paginated
from roadload_service.api.errors import ProblemError
from roadload_service.api.text import NulFreeStr
from roadload_service.audit import service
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
    page: PageDep,
    actor_id: Annotated[int | None, Query()] = None,
    object_type: Annotated[NulFreeStr | None, Query(max_length=64)] = None,
    object_id: Annotated[int | None, Query()] = None,
    action: Annotated[NulFreeStr | None, Query(max_length=64)] = None,
    since: Annotated[datetime | None, Query(description="Inclusive, ISO 8601 with zone.")] = None,
    until: Annotated[datetime | None, Query(description="Exclusive, ISO 8601 with zone.")] = None,
) -> dict[str, object]:
    """Return a page of matching entries."""
    for name, value in (("since", since), ("until", until)):
        if value is not None and value.tzinfo is None:
            raise ProblemError(422, f"query.{name}: must include a time zone (e.g. Z)")
    rows, total = service.list_entries(
        session,
        limit=page.limit,
        offset=page.offset,
        actor_id=actor_id,
        object_type=object_type,
        object_id=object_id,
        action=action,
        since=since,
        until=until,
    )
    return paginated([AuditEntryOut.model_validate(r) for r in rows], total, page)
