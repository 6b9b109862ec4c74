"""Tables of users, their API keys and the signed tokens revoked before they expire."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any

from sqlalchemy import Boolean, CheckConstraint, ForeignKey, Index, Integer, String, select
from sqlalchemy.orm import Mapped, MappedSQLExpression, column_property, mapped_column

from roadload_service.db import Base, IdPrimaryKey, one_of, utcnow


class Role(StrEnum):
    """What a user may do: read, run campaigns, or manage datasets and users."""

    VIEWER = "viewer"
    ENGINEER = "engineer"
    ADMIN = "admin"


class KeyScope(StrEnum):
    """What an API key may do, at most its owner's role."""

    READ = "read"
    WRITE = "write"
    ADMIN = "admin"


class User(IdPrimaryKey, Base):
    """A person signing in to the dashboard or owning API keys."""

    __tablename__ = "users"
    __table_args__ = (CheckConstraint(one_of("role", Role), name="role"),)

    username: Mapped[str] = mapped_column(String(64), unique=True)
    password_hash: Mapped[str] = mapped_column(String(255))
    role: Mapped[str] = mapped_column(String(16), default=Role.VIEWER.value)
    disabled: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    # Copied into every session and bearer token signed for the user (claim ``epoch``); a
    # token whose epoch differs is refused. A password reset, a disable or a role change adds
    # one, which ends all the user's sessions and tokens at once (one row, no list of tokens).
    session_epoch: Mapped[int] = mapped_column(Integer, default=0, server_default="0")


class ApiKey(IdPrimaryKey, Base):
    """A key a system sends as ``X-API-Key`` or bearer token; only its hash is stored."""

    __tablename__ = "api_keys"
    __table_args__ = (
        CheckConstraint(one_of("scope", KeyScope), name="scope"),
        Index(None, "owner_id"),
    )

    owner_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(128))
    # The hash is looked up on every request, hence unique (and so indexed).
    key_hash: Mapped[str] = mapped_column(String(64), unique=True)
    prefix: Mapped[str] = mapped_column(String(16))
    scope: Mapped[str] = mapped_column(String(16), default=KeyScope.READ.value)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    expires_at: Mapped[datetime | None]
    revoked_at: Mapped[datetime | None]
    last_used_at: Mapped[datetime | None]


class RevokedToken(Base):
    """A signed token (session or bearer) revoked before its expiry, e.g. by signing out.

    Tokens are stateless JWTs, so a copied one stays valid until ``exp`` unless the server
    remembers it was revoked. Only the token's id is kept (its ``jti``, or for sessions signed
    before tokens had one the SHA-256 of their CSRF claim), never the token. A row is useless
    once `expires_at` has passed (the token is refused as expired anyway), so the sweeper
    deletes those: the table holds at most the revocations of one token lifetime.
    """

    __tablename__ = "revoked_tokens"
    __table_args__ = (Index(None, "expires_at"),)

    # Primary key: looked up on every token- or cookie-authenticated request.
    token_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"))
    expires_at: Mapped[datetime]
    revoked_at: Mapped[datetime] = mapped_column(default=utcnow)


class EventStream(Base):
    """An open Server-Sent Events stream, counted against its user's cap.

    A lease: the API process serving the stream renews ``expires_at`` at each re-check of the
    caller's credentials and deletes the row when the stream ends. A process that dies leaves
    its rows behind, and they stop counting once they expire (`roadload_service.auth.streams`),
    so a crash never locks a user out of their streams for longer than one lease.
    """

    __tablename__ = "event_streams"
    __table_args__ = (Index(None, "user_id"),)

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"))
    opened_at: Mapped[datetime] = mapped_column(default=utcnow)
    expires_at: Mapped[datetime]


def username_of(user_id: Any) -> MappedSQLExpression[str | None]:
    """Return a column property holding the name of the user whose id is in ``user_id``.

    For the tables that point at a user (an owner, an author, an actor): the name is read
    in the same query as the row (a correlated subquery on the users' primary key), so every
    answer that shows a person can carry the name and no client looks users up. None when
    the id is NULL (the system, a shared row).

    Parameters
    ----------
    user_id : mapped column
        The referring table's column, as declared in its class body.

    Returns
    -------
    sqlalchemy.orm.MappedSQLExpression
        To assign to a ``Mapped[str | None]`` attribute, e.g. ``owner_name``.
    """
    return column_property(
        select(User.username).where(User.id == user_id).correlate_except(User).scalar_subquery()
    )
