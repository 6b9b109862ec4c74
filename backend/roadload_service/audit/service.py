"""Writing and querying the audit log."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from roadload_service.audit.filters import AuditFilters
from roadload_service.audit.models import AuditEntry
from roadload_service.queries import count_of, where_given


def record(
    session: Session,
    actor_id: int | None,
    action: str,
    object_id: int | None,
    **detail: Any,
) -> AuditEntry:
    """Add an audit entry to the session (committed with the change it describes).

    Parameters
    ----------
    session : sqlalchemy.orm.Session
        The session holding the change; the entry commits or rolls back with it.
    actor_id : int or None
        The user acting; None for the system.
    action : str
        ``"<object_type>.<verb>"``, e.g. ``"vehicle.update"``; the entry's object type is the
        part before the dot (one name, so the two can never disagree).
    object_id : int or None
        The object's id.
    **detail
        JSON-serialisable facts worth keeping (never secrets).

    Returns
    -------
    AuditEntry
        The pending entry.
    """
    kind, dot, verb = action.partition(".")
    if not (kind and dot and verb):
        raise ValueError(f"an audit action is '<object_type>.<verb>', got {action!r}")
    entry = AuditEntry(
        actor_id=actor_id, action=action, object_type=kind, object_id=object_id, detail=detail
    )
    session.add(entry)
    return entry


def list_entries(
    session: Session, filters: AuditFilters, *, limit: int, offset: int
) -> tuple[list[AuditEntry], int]:
    """Return a page of audit entries, newest first, and the number matching ``filters``."""
    query = where_given(
        select(AuditEntry),
        (AuditEntry.actor_id, filters.actor_id),
        (AuditEntry.object_type, filters.object_type),
        (AuditEntry.object_id, filters.object_id),
        (AuditEntry.action, filters.action),
    )
    if filters.since is not None:
        query = query.where(AuditEntry.at >= filters.since)
    if filters.until is not None:
        query = query.where(AuditEntry.at < filters.until)
    rows = session.scalars(
        query.order_by(AuditEntry.at.desc(), AuditEntry.id.desc()).limit(limit).offset(offset)
    ).all()
    return list(rows), count_of(session, query)
