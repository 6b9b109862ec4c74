"""Writing and querying the audit log."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from roadload_service.audit.models import AuditEntry


def record(
    session: Session,
    actor_id: int | None,
    action: str,
    object_type: str,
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
        ``"<object_type>.<verb>"``, e.g. ``"vehicle.update"``.
    object_type : str
        E.g. ``"vehicle"``.
    object_id : int or None
        The object's id.
    **detail
        JSON-serialisable facts worth keeping (never secrets).

    Returns
    -------
    AuditEntry
        The pending entry.
    """
    entry = AuditEntry(
        actor_id=actor_id,
        action=action,
        object_type=object_type,
        object_id=object_id,
        detail=detail,
    )
    session.add(entry)
    return entry


def list_entries(
    session: Session,
    *,
    limit: int,
    offset: int,
    actor_id: int | None = None,
    object_type: str | None = None,
    object_id: int | None = None,
    action: str | None = None,
    since: datetime | None = None,
    until: datetime | None = None,
) -> tuple[list[AuditEntry], int]:
    """Return a page of audit entries, newest first, and the number matching the filters.

    ``since`` is inclusive and ``until`` exclusive.
    """
    query = select(AuditEntry)
    if actor_id is not None:
        query = query.where(AuditEntry.actor_id == actor_id)
    if object_type is not None:
        query = query.where(AuditEntry.object_type == object_type)
    if object_id is not None:
        query = query.where(AuditEntry.object_id == object_id)
    if action is not None:
        query = query.where(AuditEntry.action == action)
    if since is not None:
        query = query.where(AuditEntry.at >= since)
    if until is not None:
        query = query.where(AuditEntry.at < until)
    total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
    rows = session.scalars(
        query.order_by(AuditEntry.at.desc(), AuditEntry.id.desc()).limit(limit).offset(offset)
    ).all()
    return list(rows), total
