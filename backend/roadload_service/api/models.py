"""Tables of the HTTP layer itself: stored responses of idempotent POSTs, rate-limit buckets."""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import ForeignKey, Index, String, Text, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from roadload_service.db import Base, IdPrimaryKey, utcnow


class IdempotencyKey(IdPrimaryKey, Base):
    """A client's ``Idempotency-Key`` on one route, and the response it got.

    `status_code` NULL marks a request still being processed (a concurrent retry then gets a
    409 instead of running the action twice).
    """

    __tablename__ = "idempotency_keys"
    __table_args__ = (
        UniqueConstraint("user_id", "route", "key"),
        Index(None, "created_at"),
    )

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


class RateBucket(Base):
    """The token bucket of one rate-limit key, shared by every API process on the database.

    `tokens` is the count at `updated_at`; the bucket refills continuously from there (see
    `roadload_service.api.limits.TokenBucket`). A bucket not touched for a minute is full
    again, the same as a missing row, so the sweeper deletes such rows.
    """

    __tablename__ = "rate_buckets"
    __table_args__ = (Index(None, "updated_at"),)

    # "<limiter>:<kind>:<value>", e.g. "login:ip:10.0.0.7"; long values are hashed to fit.
    key: Mapped[str] = mapped_column(String(128), primary_key=True)
    tokens: Mapped[float]
    updated_at: Mapped[datetime]
