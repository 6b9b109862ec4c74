"""Tables of the HTTP layer itself: stored responses of idempotent POSTs."""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import ForeignKey, Index, String, Text, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from roadload_service.db import Base, utcnow


class IdempotencyKey(Base):
    """A client's ``Idempotency-Key`` on one route, and the response it got.

    `status_code` NULL marks a request still being processed (a concurrent retry then gets a
    409 instead of running the action twice).
    """

    __tablename__ = "idempotency_keys"
    __table_args__ = (
        UniqueConstraint("user_id", "route", "key"),
        Index(None, "created_at"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"))
    key: Mapped[str] = mapped_column(String(255))
    # Method and concrete path, e.g. "POST /api/v1/regions/3/versions".
    route: Mapped[str] = mapped_column(String(512))
    # SHA-256 of what the request sent, to tell a retry from a different request.
    fingerprint: Mapped[str] = mapped_column(String(64))
    status_code: Mapped[int | None]
    response_body: Mapped[str | None] = mapped_column(Text)
    location: Mapped[str | None] = mapped_column(String(1024))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
