"""Server-Sent Events streams: a per-user cap, and the caller's credentials checked while open.

An event stream (``GET /campaigns/{id}/events``) lives up to an hour, far longer than the one
credential check of an ordinary request. So that signing out, a revoked key or a disabled
user ends it too, the stream is wrapped (`guarded`): every ``event_stream_recheck_s`` seconds
the credentials it opened with are checked again (`roadload_service.auth.deps.still_valid`),
and the stream ends with an ``unauthorized`` event when they no longer hold.

Each open stream is a lease row (``event_streams``) of its user, renewed at every re-check
and deleted when the stream ends, so the cap (``max_event_streams_per_user``) holds across
all API processes on one database. Rows of a process that died stop counting when their lease
expires (`LEASE_RECHECKS` re-check intervals).
"""

from __future__ import annotations

import asyncio
import json
import math
import secrets
import time
from collections.abc import AsyncGenerator, AsyncIterator
from contextlib import suppress
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta

import anyio
from fastapi import Request
from sqlalchemy import delete, func, select, update
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from roadload_service.api.errors import ProblemError
from roadload_service.auth.deps import Principal, still_valid
from roadload_service.auth.models import EventStream, User
from roadload_service.db import delete_older_than
from roadload_service.settings import Settings

LEASE_RECHECKS = 3
"""A stream's lease lasts this many re-check intervals: a renewal late by one or two (a busy
thread pool, a slow database) does not drop a live stream from the count."""

UNAUTHORIZED_EVENT = "unauthorized"
"""Name of the last event of a stream whose credentials no longer hold."""


def _lease(settings: Settings) -> timedelta:
    return timedelta(seconds=LEASE_RECHECKS * settings.event_stream_recheck_s)


def _take_slot(session: Session, settings: Settings, user_id: int, lease_id: str) -> int | None:
    """Insert the lease of a new stream unless the user has the cap; return the count if full.

    One write transaction. On PostgreSQL the user's row is locked first, so two streams the
    same user opens at once are counted one after the other (SQLite's ``BEGIN IMMEDIATE``
    serialises writers anyway); ``FOR NO KEY UPDATE`` does not block inserts naming the user.
    """
    now = datetime.now(UTC)
    try:
        session.execute(select(User.id).where(User.id == user_id).with_for_update(key_share=True))
        # The user's leases that expired (their process died) first: they no longer count.
        session.execute(
            delete(EventStream)
            .where(EventStream.user_id == user_id, EventStream.expires_at < now)
            .execution_options(synchronize_session=False)
        )
        count = session.scalar(
            select(func.count()).select_from(EventStream).where(EventStream.user_id == user_id)
        )
        if int(count or 0) >= settings.max_event_streams_per_user:
            session.rollback()
            return int(count or 0)
        session.add(EventStream(id=lease_id, user_id=user_id, expires_at=now + _lease(settings)))
        session.commit()
    except BaseException:
        session.rollback()
        raise
    return None


@dataclass
class StreamGuard:
    """The lease of one open stream and the re-checks of its caller's credentials.

    Attributes
    ----------
    principal : Principal
        Who opened the stream, with the credentials they used.
    lease_id : str
        The stream's row in ``event_streams``.
    settings : Settings
        Supplies the re-check interval and the lease length.
    factory : sessionmaker
        Sessions of the app's writing engine (each re-check renews the lease).
    """

    principal: Principal
    lease_id: str
    settings: Settings
    factory: sessionmaker[Session]
    _next_check: float = field(default=0.0, repr=False)
    _released: bool = field(default=False, repr=False)

    def __post_init__(self) -> None:
        # The request was authenticated just now: the first re-check is one interval away.
        self._next_check = time.monotonic() + self.settings.event_stream_recheck_s

    def seconds_to_check(self) -> float:
        """Return the seconds until the next re-check is due (0 when it is)."""
        return max(0.0, self._next_check - time.monotonic())

    async def check(self) -> str | None:
        """Re-check the credentials if due; return why the stream must end, or None."""
        if time.monotonic() < self._next_check:
            return None
        reason = await run_in_threadpool(self._check_and_renew)
        self._next_check = time.monotonic() + self.settings.event_stream_recheck_s
        return reason

    def _check_and_renew(self) -> str | None:
        with self.factory() as session:
            reason = still_valid(session, self.principal)
            if reason is None:
                expires = datetime.now(UTC) + _lease(self.settings)
                result = session.execute(
                    update(EventStream)
                    .where(EventStream.id == self.lease_id)
                    .values(expires_at=expires)
                    .execution_options(synchronize_session=False)
                )
                if not getattr(result, "rowcount", 1):
                    # Purged as expired (this process stalled longer than a lease): counted
                    # again, as the stream is still open.
                    session.add(
                        EventStream(
                            id=self.lease_id, user_id=self.principal.user.id, expires_at=expires
                        )
                    )
            session.commit()
        return reason

    def _delete(self) -> None:
        with self.factory() as session:
            session.execute(
                delete(EventStream)
                .where(EventStream.id == self.lease_id)
                .execution_options(synchronize_session=False)
            )
            session.commit()

    async def release(self) -> None:
        """Delete the lease (once); shielded, as it runs while the stream is being cancelled."""
        if self._released:
            return
        self._released = True
        with anyio.CancelScope(shield=True):
            await run_in_threadpool(self._delete)


async def open_stream(request: Request, principal: Principal) -> StreamGuard:
    """Count a new stream of ``principal``'s user against the cap and return its guard.

    Raises
    ------
    ProblemError
        429 with ``Retry-After`` when the user has ``max_event_streams_per_user`` streams open.
    """
    settings: Settings = request.app.state.settings
    factory: sessionmaker[Session] = request.app.state.sessionmaker
    lease_id = secrets.token_hex(16)

    def take() -> int | None:
        with factory() as session:
            return _take_slot(session, settings, principal.user.id, lease_id)

    full = await run_in_threadpool(take)
    if full is not None:
        limit = settings.max_event_streams_per_user
        retry = max(1, math.ceil(settings.event_stream_recheck_s))
        raise ProblemError(
            429,
            f"too many open event streams: you have {full} and the limit is {limit} per user "
            "(ROADLOAD_MAX_EVENT_STREAMS_PER_USER); close one (e.g. a dashboard tab) and "
            f"retry in {retry} s",
            headers={"Retry-After": str(retry)},
            limit=limit,
            open=full,
            retry_after_s=retry,
        )
    return StreamGuard(principal=principal, lease_id=lease_id, settings=settings, factory=factory)


def unauthorized_event(reason: str) -> bytes:
    """Return the last event of a stream whose credentials no longer hold."""
    payload = json.dumps({"status": 401, "detail": reason}, separators=(",", ":"))
    return f"event: {UNAUTHORIZED_EVENT}\ndata: {payload}\n\n".encode()


async def guarded(guard: StreamGuard, body: AsyncIterator[bytes]) -> AsyncIterator[bytes]:
    """Pass ``body``'s chunks on, re-checking the credentials as `StreamGuard.check` says.

    The body may be quiet for long (a queued campaign sends nothing between keep-alives), so
    its next chunk is awaited as a task, at most until the next re-check is due. When the
    credentials no longer hold, the body is stopped and the stream ends with an
    ``unauthorized`` event (a reconnecting EventSource then gets 401). The lease is released
    however the stream ends: the body finished, the check failed, or the client went away.
    """
    pending: asyncio.Future[bytes] | None = None
    try:
        while True:
            if pending is None:
                pending = asyncio.ensure_future(anext(body))
            done, _ = await asyncio.wait({pending}, timeout=guard.seconds_to_check())
            if pending in done:
                try:
                    chunk = pending.result()
                except StopAsyncIteration:
                    pending = None
                    return
                pending = None
                yield chunk
            reason = await guard.check()
            if reason is not None:
                yield unauthorized_event(reason)
                return
    finally:
        with anyio.CancelScope(shield=True):
            if pending is not None:
                pending.cancel()
                with suppress(asyncio.CancelledError, Exception):
                    await pending
            if isinstance(body, AsyncGenerator):
                with suppress(RuntimeError):  # already closed by the cancellation above
                    await body.aclose()
        await guard.release()


def purge_expired_streams(session: Session, now: datetime | None = None) -> int:
    """Delete the leases that expired (of API processes that died); return how many.

    Opening a stream deletes its user's expired leases already; this catches the users who
    never open another. The caller commits (the sweeper runs it in its own transaction).
    """
    cutoff = now if now is not None else datetime.now(UTC)
    return delete_older_than(session, EventStream.expires_at, cutoff)
