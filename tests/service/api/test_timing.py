"""``Server-Timing``: every response says how long the service took, and the figure is right."""

from __future__ import annotations

import asyncio
import re
import time
from collections.abc import AsyncIterator

from fastapi import FastAPI
from fastapi.responses import StreamingResponse
from fastapi.testclient import TestClient

from roadload_service.api.timing import ServerTimingMiddleware

from .conftest import Actor, StrictClient

PATTERN = re.compile(r"^app;dur=(\d+\.\d)$")


def _duration_ms(value: str | None) -> float:
    assert value is not None, "no Server-Timing header"
    match = PATTERN.match(value)
    assert match, value
    return float(match.group(1))


def test_every_kind_of_response_carries_it(client: StrictClient, viewer: Actor) -> None:
    for response in (
        client.get("/healthz"),
        client.get("/api/v1/regions", headers=viewer.headers),
        client.get("/api/v1/regions/999999", headers=viewer.headers),  # 404 problem
        client.get("/api/v1/regions"),  # 401 problem
        client.get("/api/v1/regions?limit=-1", headers=viewer.headers),  # 422
    ):
        assert _duration_ms(response.headers.get("server-timing")) >= 0, response.url


def _timed_app() -> FastAPI:
    app = FastAPI()
    app.add_middleware(ServerTimingMiddleware)

    @app.get("/sleep")
    async def sleep() -> dict[str, bool]:
        await asyncio.sleep(0.2)
        return {"slept": True}

    @app.get("/stream")
    async def stream() -> StreamingResponse:
        async def body() -> AsyncIterator[bytes]:
            yield b"first\n"
            await asyncio.sleep(0.3)
            yield b"late\n"

        await asyncio.sleep(0.1)
        return StreamingResponse(body(), media_type="text/plain")

    return app


def test_the_duration_is_the_time_spent_in_the_service() -> None:
    # An endpoint that sleeps 200 ms: the header says at least that, and no more than the
    # client saw from its side (which includes everything the service did).
    with TestClient(_timed_app()) as client:
        began = time.perf_counter()
        response = client.get("/sleep")
        seen_ms = (time.perf_counter() - began) * 1000.0
    reported = _duration_ms(response.headers.get("server-timing"))
    assert 200.0 <= reported <= seen_ms
    assert response.json() == {"slept": True}


def test_a_stream_reports_its_time_to_first_byte() -> None:
    # The header goes out with the status, before the body: 100 ms of set-up, not the 300 ms
    # the stream then runs on; the body is passed through whole.
    with TestClient(_timed_app()) as client:
        response = client.get("/stream")
    reported = _duration_ms(response.headers.get("server-timing"))
    assert 100.0 <= reported < 300.0
    assert response.text == "first\nlate\n"
