"""Reading raw request bodies under a size cap (CSV and JSON imports)."""

from __future__ import annotations

from collections.abc import Callable

from fastapi import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from roadload_service.api.errors import ProblemError, problem_response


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


class BodyLimitMiddleware:
    """ASGI middleware refusing bodies above `MAX_BODY_BYTES` with a 413 problem.

    A ``Content-Length`` above the cap is refused before the body is read; a chunked body is
    counted as it arrives and cut off at the first byte past the cap.

    Parameters
    ----------
    app : ASGI application
    max_bytes : int
        The cap.
    exempt : callable
        ``exempt(method, path)`` is true for routes that stream and cap their bodies
        themselves.
    """

    def __init__(
        self,
        app: ASGIApp,
        *,
        max_bytes: int = MAX_BODY_BYTES,
        exempt: Callable[[str, str], bool] = lambda method, path: False,
    ) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.exempt = exempt

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Pass the request on, counting its body."""
        if scope["type"] != "http" or self.exempt(scope["method"], scope["path"]):
            await self.app(scope, receive, send)
            return
        for name, value in scope["headers"]:
            if name == b"content-length" and value.isdigit() and int(value) > self.max_bytes:
                response = problem_response(
                    413, f"request body exceeds the limit of {self.max_bytes} bytes"
                )
                await response(scope, receive, send)
                return
        seen = 0
        limit = self.max_bytes

        async def counted() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise too_large(limit)
            return message

        await self.app(scope, counted, send)
