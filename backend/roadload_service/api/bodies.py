"""Request bodies under caps.

Raw bodies read by views under a size cap (CSV and JSON imports), and the middleware that
bounds every body before it is read (`BodyLimitMiddleware`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import Request
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from roadload_service.api.deps import SESSION_COOKIE
from roadload_service.api.errors import ProblemError, problem_response
from roadload_service.settings import Settings

Authenticate = Callable[[Request, Session, Settings], object]
"""Checks a request's credentials, raising the problem a view would answer."""


def too_large(limit: int) -> ProblemError:
    """Return the 413 problem for a body above ``limit`` bytes."""
    return ProblemError(413, f"request body exceeds the limit of {limit} bytes", limit=limit)


def declared_length(request: Request, limit: int) -> int | None:
    """Return the ``Content-Length``; 413 at once when it already exceeds ``limit``."""
    header = request.headers.get("content-length")
    if header is None:
        return None
    try:
        length = int(header)
    except ValueError:
        raise ProblemError(400, "invalid Content-Length header") from None
    if length > limit:
        raise too_large(limit)
    return length


async def read_capped(request: Request, limit: int) -> bytes:
    """Return the body, refusing (413) more than ``limit`` bytes, declared or streamed.

    A chunked body has no ``Content-Length``, so the count is kept while reading and the read
    stops at the first byte past the limit instead of buffering an unbounded body.
    """
    declared_length(request, limit)
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise too_large(limit)
        chunks.append(chunk)
    return b"".join(chunks)


async def read_text(request: Request, limit: int) -> str:
    """Return the body decoded as UTF-8 (a BOM is dropped); 422 when it is not UTF-8."""
    raw = await read_capped(request, limit)
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ProblemError(
            422, f"body is not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from exc


MAX_BODY_BYTES = 32 * 1024 * 1024
"""Largest body of an ordinary (buffered JSON or form) request.

FastAPI reads such bodies whole into memory; without a cap one request could exhaust it.
Streamed uploads (measurements) are exempt and enforce ``Settings.max_upload_bytes`` themselves.
"""


ANONYMOUS_SETTING = "ROADLOAD_MAX_ANONYMOUS_BODY_BYTES"
CONCURRENT_SETTING = "ROADLOAD_MAX_CONCURRENT_LARGE_REQUESTS"
LARGE_REQUESTS_RETRY_AFTER_S = 2
"""``Retry-After`` of a large request refused because as many are being read: uploads of a
few MB take seconds; a client told to come back soon finds a free slot."""

_CREDENTIAL_HEADERS = (b"authorization", b"x-api-key")


def _carries_credentials(headers: list[tuple[bytes, bytes]]) -> bool:
    """Whether a request presents any credentials (valid or not): a key, a token, a cookie."""
    for name, value in headers:
        if name in _CREDENTIAL_HEADERS and value.strip():
            return True
        if name == b"cookie" and SESSION_COOKIE.encode() + b"=" in value:
            return True
    return False


class BodyLimitMiddleware:
    """ASGI middleware bounding what a request body may cost before anything reads it.

    In this order, on the request's headers alone:

    * a caller presenting no credentials (no ``Authorization``, ``X-API-Key`` or session
      cookie) may send at most ``Settings.max_anonymous_body_bytes`` (413 naming the limit):
      nothing an unauthenticated client sends is buffered or parsed beyond that;
    * any other body above `MAX_BODY_BYTES` is refused (413), except on routes that stream
      and cap their bodies themselves (``exempt``);
    * a large body (above ``Settings.large_body_bytes``, or chunked: of unknown length) has
      its credentials checked first, in a worker thread, and an invalid one is answered 401
      (403 for a cookie without its CSRF header) without reading it; then at most
      ``Settings.max_concurrent_large_requests`` of them are read at once in this process
      (503 with ``Retry-After`` for one more).

    A chunked body is counted as it arrives and cut off at the first byte past its cap.

    Parameters
    ----------
    app : ASGI application
    authenticate : callable
        ``authenticate(request, session, settings)`` checks the request's credentials as the
        views will, raising the `ProblemError` they would answer (the auth domain's
        `roadload_service.auth.deps.authenticate`; this layer imports no domain).
    max_bytes : int
        The cap of an authenticated request's buffered body.
    exempt : callable
        ``exempt(method, path)`` is true for routes that stream and cap their bodies
        themselves (exempt from ``max_bytes`` only).

    Notes
    -----
    The settings and the session factory are the app's (``scope["app"].state``), read per
    request. A request that is refused before its body is read makes the server drop the
    unread body (uvicorn discards it, or closes the connection), so a 32 MiB body from an
    anonymous client costs the API a header parse and a small response.
    """

    def __init__(
        self,
        app: ASGIApp,
        *,
        authenticate: Authenticate,
        max_bytes: int = MAX_BODY_BYTES,
        exempt: Callable[[str, str], bool] = lambda method, path: False,
    ) -> None:
        self.app = app
        self.authenticate = authenticate
        self.max_bytes = max_bytes
        self.exempt = exempt
        self.large_in_flight = 0
        """Large requests this process is reading now (the event loop's: no lock needed)."""

    def _credentials_problem(self, scope: Scope, state: Any) -> ProblemError | None:
        """Authenticate a request from its headers, as the views will; the problem, or None.

        Runs in a worker thread (a database read: the key, the revocation list, the user). A
        database error is not the client's: None lets the request on, whose views then answer
        as they do for any database trouble (503).
        """
        try:
            with state.read_sessionmaker() as session:
                self.authenticate(Request(scope), session, state.settings)
        except ProblemError as problem:
            return problem
        except SQLAlchemyError:
            return None
        return None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Pass the request on, or refuse it before its body is read."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        state = scope["app"].state
        settings: Settings = state.settings
        headers: list[tuple[bytes, bytes]] = scope["headers"]
        declared: int | None = None
        chunked = False
        for name, value in headers:
            if name == b"content-length" and value.isdigit():
                declared = int(value)
            elif name == b"transfer-encoding":
                chunked = True
        exempt = self.exempt(scope["method"], scope["path"])
        if not _carries_credentials(headers):
            limit = settings.max_anonymous_body_bytes
            if declared is not None and declared > limit:
                await self._refuse(scope, receive, send, _anonymous_too_large(limit))
                return
            await self.app(scope, _counted(receive, limit, anonymous=True), send)
            return
        if not exempt and declared is not None and declared > self.max_bytes:
            await self._refuse(scope, receive, send, too_large(self.max_bytes))
            return
        large = (declared is None and chunked) or (
            declared is not None and declared > settings.large_body_bytes
        )
        counted = receive if exempt else _counted(receive, self.max_bytes)
        if not large:
            await self.app(scope, counted, send)
            return
        problem = await run_in_threadpool(self._credentials_problem, scope, state)
        if problem is not None:
            await self._refuse(scope, receive, send, problem)
            return
        limit = settings.max_concurrent_large_requests
        if self.large_in_flight >= limit:
            await self._refuse(scope, receive, send, _too_many_large(limit))
            return
        self.large_in_flight += 1
        try:
            await self.app(scope, counted, send)
        finally:
            self.large_in_flight -= 1

    @staticmethod
    async def _refuse(scope: Scope, receive: Receive, send: Send, problem: ProblemError) -> None:
        response = problem_response(
            problem.status,
            problem.detail,
            title=problem.title,
            headers=problem.headers,
            **problem.extra,
        )
        await response(scope, receive, send)


def _counted(receive: Receive, limit: int, *, anonymous: bool = False) -> Receive:
    seen = 0

    async def counted() -> Message:
        nonlocal seen
        message = await receive()
        if message["type"] == "http.request":
            seen += len(message.get("body", b""))
            if seen > limit:
                raise _anonymous_too_large(limit) if anonymous else too_large(limit)
        return message

    return counted


def _anonymous_too_large(limit: int) -> ProblemError:
    return ProblemError(
        413,
        f"request body exceeds the limit of {limit} bytes for a request without credentials "
        f"({ANONYMOUS_SETTING}); sign in, or send a bearer token, an X-API-Key or the session "
        "cookie with the request",
        limit=limit,
        setting=ANONYMOUS_SETTING,
    )


def _too_many_large(limit: int) -> ProblemError:
    seconds = LARGE_REQUESTS_RETRY_AFTER_S
    return ProblemError(
        503,
        f"the server is reading {limit} large request bodies, its limit "
        f"({CONCURRENT_SETTING}); retry in {seconds} s",
        headers={"Retry-After": str(seconds)},
        limit=limit,
        setting=CONCURRENT_SETTING,
        retry_after_s=seconds,
    )
