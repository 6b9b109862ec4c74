"""Campaign event streams re-check their caller's credentials and are capped per user.

Real streams: the app is served by uvicorn on a free port (in a thread of this process) and
read with httpx as a browser's EventSource would, so a stream stays open while the test signs
out, revokes or disables underneath it. Both databases (the API tests' backends).
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from typing import Any

import httpx
import pytest
import uvicorn
from fastapi import FastAPI
from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session

from roadload_service.app import create_app
from roadload_service.auth.models import EventStream, Role
from roadload_service.auth.tokens import create_token
from roadload_service.settings import Settings
from tests.service.api.conftest import PASSWORD, PROBLEM, Actor, StrictClient, make_actor

from .test_campaigns import API, create

RECHECK_S = 0.3
CAP = 2
READ_TIMEOUT_S = 20.0
"""Longest wait for the next line of a stream: a stream that should have ended but did not
fails the test instead of hanging it (the streams are asked to last 60 s)."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@pytest.fixture
def served(app: FastAPI, settings: Settings, engine: Engine) -> Iterator[str]:
    """Serve a fresh app on the test database with quick re-checks and a cap of 2 streams."""
    changed = settings.model_copy(
        update={"event_stream_recheck_s": RECHECK_S, "max_event_streams_per_user": CAP}
    )
    port = _free_port()
    config = uvicorn.Config(
        create_app(changed, engine=engine), host="127.0.0.1", port=port, log_level="warning"
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(30)


@contextmanager
def _stream(base: str, campaign_id: int, **kwargs: Any) -> Iterator[httpx.Response]:
    timeout = httpx.Timeout(10.0, read=READ_TIMEOUT_S)
    with (
        httpx.Client(base_url=base, timeout=timeout, **kwargs) as http,
        http.stream(
            "GET", f"{API}/campaigns/{campaign_id}/events", params={"max_seconds": 60}
        ) as response,
    ):
        yield response


def _events(response: httpx.Response) -> Iterator[tuple[str, dict[str, Any]]]:
    fields: dict[str, str] = {}
    for line in response.iter_lines():
        if not line:
            if "event" in fields:
                yield fields["event"], json.loads(fields["data"])
            fields = {}
        elif not line.startswith(":"):
            name, _, value = line.partition(": ")
            fields[name] = value


def _open_streams(engine: Engine, user_id: int) -> int:
    with Session(engine) as session:
        query = select(func.count()).select_from(EventStream)
        return int(session.scalar(query.where(EventStream.user_id == user_id)) or 0)


def _wait_for(what: str, check: Callable[[], bool], timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def _ended_by(
    base: str, campaign_id: int, headers: dict[str, str], act: Callable[[], None], **kw: Any
) -> dict[str, Any]:
    """Open a stream, act once it is open, and return the data of its last event."""
    with _stream(base, campaign_id, headers=headers, **kw) as response:
        assert response.status_code == 200, response.read()
        events = _events(response)
        name, data = next(events)
        assert name == "status" and data["status"] == "queued"
        act()
        rest = list(events)
    assert [name for name, _ in rest] == ["unauthorized"], rest
    last: dict[str, Any] = rest[-1][1]
    assert last["status"] == 401
    return last


def test_a_stream_ends_when_its_token_signs_out(
    served: str, client: StrictClient, engine: Engine, engineer: Actor
) -> None:
    campaign = create(client, engineer)
    got = client.post(
        "/api/v1/auth/token", data={"username": engineer.user.username, "password": PASSWORD}
    )
    token = {"Authorization": f"Bearer {got.json()['access_token']}"}

    def sign_out() -> None:
        assert client.post("/api/v1/auth/logout", headers=token).status_code == 204

    assert "signed out" in _ended_by(served, campaign["id"], token, sign_out)["detail"]
    # Its lease is gone, and the EventSource's reconnection is refused.
    _wait_for("the lease to be released", lambda: _open_streams(engine, engineer.id) == 0)
    with _stream(served, campaign["id"], headers=token) as response:
        assert response.status_code == 401


def test_a_stream_ends_when_its_session_is_reset_or_its_user_disabled(
    served: str, app: FastAPI, client: StrictClient, engine: Engine, settings: Settings
) -> None:
    admin = make_actor(engine, settings, Role.ADMIN)
    engineer = make_actor(engine, settings, Role.ENGINEER)
    campaign = create(client, engineer)
    # A browser session (the dashboard's cookie), ended by a password reset.
    with StrictClient(app) as browser:
        signed = browser.post(
            "/api/v1/auth/session",
            json={"username": engineer.user.username, "password": PASSWORD},
        )
        assert signed.status_code == 200
        cookies = dict(browser.cookies)

    def reset() -> None:
        change = {"password": "a different password"}
        response = client.patch(f"/api/v1/users/{engineer.id}", json=change, headers=admin.headers)
        assert response.status_code == 200

    last = _ended_by(served, campaign["id"], {}, reset, cookies=cookies)
    assert "signed out everywhere" in last["detail"]

    # An API key, ended by disabling its owner (another engineer; keys need no sign-in).
    owner = make_actor(engine, settings, Role.ENGINEER)
    made = client.post(
        "/api/v1/api-keys", json={"name": "sse", "scope": "read"}, headers=owner.headers
    )
    key = {"X-API-Key": made.json()["key"]}

    def disable() -> None:
        change = {"disabled": True}
        response = client.patch(f"/api/v1/users/{owner.id}", json=change, headers=admin.headers)
        assert response.status_code == 200

    assert "disabled" in _ended_by(served, campaign["id"], key, disable)["detail"]


@pytest.mark.slow  # seconds of one test: the full suite runs it, the quick loop not
def test_a_stream_ends_when_its_key_is_revoked_or_its_token_expires(
    served: str, client: StrictClient, settings: Settings, engineer: Actor
) -> None:
    campaign = create(client, engineer)
    made = client.post(
        "/api/v1/api-keys", json={"name": "sse", "scope": "read"}, headers=engineer.headers
    )
    key = {"X-API-Key": made.json()["key"]}

    def revoke() -> None:
        response = client.delete(f"/api/v1/api-keys/{made.json()['id']}", headers=engineer.headers)
        assert response.status_code == 200

    assert "revoked" in _ended_by(served, campaign["id"], key, revoke)["detail"]
    # A token that expires while its stream is open (it was valid when the stream began).
    short = create_token(settings, engineer.id, lifetime=timedelta(seconds=2))
    last = _ended_by(served, campaign["id"], {"Authorization": f"Bearer {short}"}, lambda: None)
    assert "expired" in last["detail"]


def test_open_streams_are_capped_per_user(
    served: str, client: StrictClient, engine: Engine, engineer: Actor, other_engineer: Actor
) -> None:
    campaign = create(client, engineer)
    url = f"{API}/campaigns/{campaign['id']}/events"
    with _stream(served, campaign["id"], headers=engineer.headers) as first:
        with _stream(served, campaign["id"], headers=engineer.headers) as second:
            # One reader per stream, kept: dropping a reader closes the connection.
            readers = [_events(response) for response in (first, second)]
            assert first.status_code == second.status_code == 200
            assert [next(reader)[0] for reader in readers] == ["status", "status"]
            assert _open_streams(engine, engineer.id) == CAP
            # One more is refused, naming the limit; other users are not affected.
            with httpx.Client(base_url=served, timeout=10) as http:
                refused = http.get(url, headers=engineer.headers)
                assert refused.status_code == 429, refused.text
                assert refused.headers["content-type"].startswith(PROBLEM)
                assert refused.headers["retry-after"] == "1"
                body = refused.json()
                assert body["limit"] == CAP and body["open"] == CAP
                assert "ROADLOAD_MAX_EVENT_STREAMS_PER_USER" in body["detail"]
                assert f"the limit is {CAP} per user" in body["detail"]
            with _stream(served, campaign["id"], headers=other_engineer.headers) as theirs:
                assert theirs.status_code == 200
                assert next(_events(theirs))[0] == "status"
        # A closed stream (the client went away) frees its place.
        _wait_for("the closed stream's lease", lambda: _open_streams(engine, engineer.id) == 1)
        with _stream(served, campaign["id"], headers=engineer.headers) as third:
            assert third.status_code == 200
            reader = _events(third)
            assert next(reader)[0] == "status"
            assert _open_streams(engine, engineer.id) == CAP
            del reader, readers
    _wait_for("every lease to be released", lambda: _open_streams(engine, engineer.id) == 0)


def test_an_expired_lease_stops_counting(
    served: str, client: StrictClient, engine: Engine, engineer: Actor
) -> None:
    # The rows of an API process that died: expired leases, never deleted by their process.
    campaign = create(client, engineer)
    with Session(engine) as session:
        for index in range(CAP):
            session.add(
                EventStream(
                    id=f"dead-{engineer.id}-{index}",
                    user_id=engineer.id,
                    expires_at=datetime.now(UTC) - timedelta(seconds=1),
                )
            )
        session.commit()
    with _stream(served, campaign["id"], headers=engineer.headers) as response:
        assert response.status_code == 200
        reader = _events(response)
        assert next(reader)[0] == "status"
        # Opening purged them: only the live stream counts.
        assert _open_streams(engine, engineer.id) == 1
