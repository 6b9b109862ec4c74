"""``Server-Timing`` on every response: how long the service itself took.

A client (a load test, a browser's developer tools, a monitoring probe) sees the whole time of
a request: the network, its own stalls, queueing in the kernel and in this process. The
header separates out the service's share: from the moment this process's ASGI application was
called with the request to the moment it sent the response's start (status and headers),
as ``app;dur=<ms>`` (W3C Server Timing). For a streamed response (server-sent events) that is
the time to the first byte, which is what a client waits for too.

A raw ASGI middleware rather than Starlette's ``BaseHTTPMiddleware``: it must cost next to
nothing on every request, and must not change how bodies and streams flow.
"""

from __future__ import annotations

import time

from starlette.types import ASGIApp, Message, Receive, Scope, Send

HEADER = b"server-timing"


class ServerTimingMiddleware:
    """Add ``Server-Timing: app;dur=<ms>`` to every HTTP response.

    Parameters
    ----------
    app : ASGIApp
        The application to time.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Pass the request on, stamping the response start with the time taken so far."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        began = time.perf_counter()

        async def stamped(message: Message) -> None:
            if message["type"] == "http.response.start":
                elapsed_ms = (time.perf_counter() - began) * 1000.0
                headers = list(message.get("headers", []))
                headers.append((HEADER, f"app;dur={elapsed_ms:.1f}".encode()))
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, stamped)
