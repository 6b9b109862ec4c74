"""``Idempotency-Key`` on POSTs: a retried request gets the first response, not a second action.

A client that does not know whether its POST arrived (timeout, dropped connection) sends it
again with the same key. Same key, same user, same route and same body: the stored status,
body and ``Location`` are replayed. Same key with a different body: 422. Same key while the
first request is still running: 409. Keys are kept for `KEY_TTL`, then purged by the
sweeper (`purge_expired_keys`).

Views opt in with ``idem: IdempotencyDep`` and return ``idem.respond(status, body, location)``.
The key row is written in its own transaction before the view runs (so concurrent retries see
it) and removed if the view fails, so a request that got an error can be retried as is. All of
it goes through the request's own session: a second session opened while the request's one
holds SQLite's write lock would wait for a lock its own request never lets go of.
"""

from __future__ import annotations

import hashlib
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager, contextmanager
from datetime import UTC, datetime, timedelta
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.responses import JSONResponse, Response
from sqlalchemy import delete, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from roadload_service.api.errors import ProblemError
from roadload_service.api.models import IdempotencyKey
from roadload_service.db import delete_older_than

HEADER = "Idempotency-Key"
KEY_TTL = timedelta(hours=24)
"""How long a stored response is replayed; an older key counts as new."""
ABANDONED_AFTER = timedelta(minutes=10)
"""A claim without a response older than this belongs to a request that died with its server
(a view runs seconds, and an upload claims its key only once the body is in)."""
IN_PROGRESS_RETRY_AFTER_S = 2
MAX_KEY_LENGTH = 255


class _Replay(Exception):
    """Raised by the dependency to answer with a stored response without running the view."""

    def __init__(self, response: Response) -> None:
        super().__init__("idempotent replay")
        self.response = response


class Idempotency:
    """The idempotency state of one request (inactive when no key was sent).

    Attributes
    ----------
    key : str or None
        The client's ``Idempotency-Key``.
    """

    def __init__(self, session: Session, user_id: int, route: str, key: str | None) -> None:
        self.key = key
        self._session = session
        self._user_id = user_id
        self._route = route
        self._row_id: int | None = None

    def begin(self, fingerprint: str) -> Response | None:
        """Claim the key for this request, or return the stored response of an earlier one.

        Parameters
        ----------
        fingerprint : str
            Digest of what the request sent (body, query), compared with the stored one.

        Returns
        -------
        fastapi.responses.Response or None
            The replayed response; None when this request is the first (or no key was sent).

        Raises
        ------
        ProblemError
            422 when the key was used with a different request, 409 while the first request
            with this key is still running.
        """
        if self.key is None:
            return None
        session = self._session
        for _ in range(2):
            row = session.scalar(
                select(IdempotencyKey).where(
                    IdempotencyKey.user_id == self._user_id,
                    IdempotencyKey.route == self._route,
                    IdempotencyKey.key == self.key,
                )
            )
            if row is not None and row.created_at < datetime.now(UTC) - KEY_TTL:
                session.delete(row)
                session.commit()
                row = None
            if row is not None:
                try:
                    return self._replay(row, fingerprint)
                finally:
                    session.rollback()  # let go of the transaction (and SQLite's lock) now
            row = IdempotencyKey(
                user_id=self._user_id, key=self.key, route=self._route, fingerprint=fingerprint
            )
            session.add(row)
            try:
                session.commit()
            except IntegrityError:
                # A concurrent request with this key claimed it between our read and write
                # (PostgreSQL; on SQLite the write lock serialises the two): look again, which
                # replays or reports it in progress.
                session.rollback()
                continue
            self._row_id = row.id
            return None
        raise ProblemError(409, f"a request with this {HEADER} is in progress; retry later")

    def _replay(self, row: IdempotencyKey, fingerprint: str) -> Response:
        if row.fingerprint != fingerprint:
            raise ProblemError(
                422,
                f"{HEADER} {self.key!r} was already used with a different request",
                title="Idempotency key reused",
            )
        if row.status_code is None:
            if row.created_at < datetime.now(UTC) - ABANDONED_AFTER:
                # Its work may or may not have committed before the server stopped: running it
                # again could do it twice, so the client is told to look instead.
                raise ProblemError(
                    409,
                    f"the request first sent with this {HEADER} at "
                    f"{row.created_at.isoformat(timespec='seconds')} never finished (the server "
                    "stopped); what it did, if anything, is stored: check (e.g. list your "
                    "objects) before sending it again with a new key",
                    title="Idempotency key abandoned",
                )
            raise ProblemError(
                409,
                f"a request with this {HEADER} is in progress; retry later",
                headers={"Retry-After": str(IN_PROGRESS_RETRY_AFTER_S)},
            )
        headers = {"Idempotent-Replayed": "true"}
        if row.location:
            headers["Location"] = row.location
        return Response(
            content=row.response_body or "",
            status_code=row.status_code,
            headers=headers,
            media_type="application/json",
        )

    def respond(self, status_code: int, content: Any, location: str | None = None) -> JSONResponse:
        """Return the view's JSON response, stored first for replay when a key was sent.

        Parameters
        ----------
        status_code : int
            E.g. 201.
        content : Any
            A Pydantic model or JSON-compatible value.
        location : str, optional
            Sent as the ``Location`` header (and replayed with it).

        Returns
        -------
        fastapi.responses.JSONResponse
        """
        body = jsonable_encoder(content)
        headers = {"Location": location} if location else None
        response = JSONResponse(body, status_code=status_code, headers=headers)
        if self._row_id is not None:
            # The view has committed its work; whatever it read since is discarded.
            session = self._session
            session.rollback()
            row = session.get(IdempotencyKey, self._row_id)
            if row is not None:
                row.status_code = status_code
                row.response_body = bytes(response.body).decode("utf-8")
                row.location = location
                session.commit()
            self._row_id = None
        return response

    def release(self) -> None:
        """Forget the claim of a request that failed, so the client may retry with the key."""
        if self._row_id is None:
            return
        session = self._session
        # Whatever the failed view left pending is dropped before the key is.
        session.rollback()
        session.execute(delete(IdempotencyKey).where(IdempotencyKey.id == self._row_id))
        session.commit()
        self._row_id = None


def purge_expired_keys(session: Session, now: datetime | None = None) -> int:
    """Delete the keys older than `KEY_TTL`; return how many.

    Such a key is never replayed again (`Idempotency.begin` treats it as new), so deleting it
    changes no answer; it keeps the table, which holds whole response bodies, from growing
    with every keyed request ever made. The sweeper runs it; the caller commits.
    """
    cutoff = (now if now is not None else datetime.now(UTC)) - KEY_TTL
    return delete_older_than(session, IdempotencyKey.created_at, cutoff)


def _key_of(request: Request) -> str | None:
    key = request.headers.get(HEADER)
    if key is None:
        return None
    key = key.strip()
    if not key or len(key) > MAX_KEY_LENGTH:
        raise ProblemError(422, f"{HEADER} must be 1 to {MAX_KEY_LENGTH} characters")
    return key


def _new(request: Request, user_id: int, session: Session) -> Idempotency:
    key = _key_of(request)
    route = f"{request.method} {request.url.path}"
    return Idempotency(session, user_id, route, key)


def _fingerprint(request: Request, body: bytes) -> str:
    digest = hashlib.sha256(request.url.query.encode())
    digest.update(b"\0")
    digest.update(body)
    return digest.hexdigest()


@asynccontextmanager
async def request_guard(
    request: Request, user_id: int, session: Session
) -> AsyncIterator[Idempotency]:
    """Guard a POST with a buffered body (JSON, forms): replay a repeated request.

    The dependency (`roadload_service.auth.deps.IdempotencyDep`) supplies the user.

    Yields
    ------
    Idempotency
        Whose `Idempotency.respond` the view returns.
    """
    idem = _new(request, user_id, session)
    if idem.key is not None:
        # FastAPI has already read (and cached) the body to parse it, so this costs nothing.
        fingerprint = _fingerprint(request, await request.body())
        replay = await run_in_threadpool(idem.begin, fingerprint)
        if replay is not None:
            raise _Replay(replay)
    try:
        yield idem
    except BaseException:
        idem.release()
        raise
    # A view that returned without `respond` (should not happen) must not block retries.
    idem.release()


@contextmanager
def deferred_guard(request: Request, user_id: int, session: Session) -> Iterator[Idempotency]:
    """Guard a streamed body: the view calls `Idempotency.begin` with its own digest.

    Yields
    ------
    Idempotency
        The view computes the fingerprint while streaming (e.g. the upload's SHA-256), then
        returns ``idem.begin(fp)`` if not None, else ``idem.respond(...)``.
    """
    idem = _new(request, user_id, session)
    try:
        yield idem
    except BaseException:
        idem.release()
        raise
    idem.release()


def fingerprint_of(*parts: str | bytes) -> str:
    """Return a digest of ``parts`` for `Idempotency.begin` (length-prefixed, unambiguous)."""
    digest = hashlib.sha256()
    for part in parts:
        data = part.encode("utf-8") if isinstance(part, str) else part
        digest.update(len(data).to_bytes(8, "big"))
        digest.update(data)
    return digest.hexdigest()


async def _replay_handler(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, _Replay)
    return exc.response


def install_idempotency(app: FastAPI) -> None:
    """Register the handler that sends replayed responses."""
    app.add_exception_handler(_Replay, _replay_handler)
