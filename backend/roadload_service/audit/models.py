"""The audit log table."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import ForeignKey, Index, String
from sqlalchemy.orm import Mapped, mapped_column

from roadload_service.auth.models import username_of
from roadload_service.db import Base, IdPrimaryKey, utcnow


class AuditEntry(IdPrimaryKey, Base):
    """One action on one object, e.g. ``dataset_version.create`` on version 7."""

    __tablename__ = "audit_log"
    __table_args__ = (
        Index(None, "object_type", "object_id"),
        Index(None, "actor_id"),
        Index(None, "at"),
    )

    # Nullable: system actions (seed, reaper) have no actor; a deleted user keeps its history.
    actor_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    action: Mapped[str] = mapped_column(String(64))
    object_type: Mapped[str] = mapped_column(String(64))
    object_id: Mapped[int | None]
    detail: Mapped[dict[str, Any]] = mapped_column(default=dict)
    at: Mapped[datetime] = mapped_column(default=utcnow)
    actor_name: Mapped[str | None] = username_of(actor_id)
