"""Sign-ins in the audit log: who signed in, and every failed attempt, under the rate limit.

A failed sign-in is an anonymous write to the audit table. Its bound is the sign-in rate
limit: an attempt the limit refuses checks no password and writes nothing, so one address
adds at most ``login_rate_per_minute`` rows a minute, whatever user names it tries.
"""

from __future__ import annotations

import secrets
from collections.abc import Iterator
from typing import Any

import pytest
from sqlalchemy import Engine

from roadload_service.app import create_app
from roadload_service.auth.models import Role
from roadload_service.settings import Settings

from .conftest import PASSWORD, Actor, StrictClient, assert_problem, make_actor

TOKEN = "/api/v1/auth/token"
SESSION = "/api/v1/auth/session"


def _address() -> str:
    """A client address of the test's own: the rate buckets live in the shared database."""
    return f"10.{secrets.randbelow(250)}.{secrets.randbelow(250)}.{secrets.randbelow(250)}"


@pytest.fixture
def caller(engine: Engine, settings: Settings) -> Iterator[tuple[StrictClient, str]]:
    """A client of a fresh app, connecting from an address of its own, 3 sign-ins a minute."""
    address = _address()
    app = create_app(settings.model_copy(update={"login_rate_per_minute": 3}), engine=engine)
    with StrictClient(app, client=(address, 50000)) as client:
        yield client, address


def _entries(client: StrictClient, admin: Actor, action: str, address: str) -> list[dict[str, Any]]:
    """The entries of ``action`` made by requests from ``address``, newest first."""
    got = client.get(
        "/api/v1/audit", params={"action": action, "limit": 500}, headers=admin.headers
    )
    assert got.status_code == 200, got.text
    return [e for e in got.json()["items"] if e["detail"].get("address") == address]


def test_a_sign_in_is_audited_as_its_user(
    caller: tuple[StrictClient, str], admin: Actor, engine: Engine, settings: Settings
) -> None:
    client, address = caller
    engineer = make_actor(engine, settings, Role.ENGINEER)
    name = engineer.user.username
    assert client.post(TOKEN, data={"username": name, "password": PASSWORD}).status_code == 200
    assert client.post(SESSION, json={"username": name, "password": PASSWORD}).status_code == 200
    entries = _entries(client, admin, "user.login", address)
    assert [(e["actor_id"], e["actor_name"], e["object_id"]) for e in entries] == [
        (engineer.user.id, name, engineer.user.id)
    ] * 2
    assert [e["detail"] for e in entries] == [
        {"via": "session", "address": address},
        {"via": "token", "address": address},
    ]


def test_failed_sign_ins_are_audited_without_an_actor(
    caller: tuple[StrictClient, str], admin: Actor, engine: Engine, settings: Settings
) -> None:
    client, address = caller
    engineer = make_actor(engine, settings, Role.ENGINEER)
    disabled = make_actor(engine, settings, Role.ENGINEER, disabled=True)
    unknown = f"nobody-{secrets.token_hex(4)}"
    form = {"username": engineer.user.username, "password": "not the password"}
    assert_problem(client.post(TOKEN, data=form), 401)
    form = {"username": disabled.user.username, "password": PASSWORD}
    assert_problem(client.post(SESSION, json=form), 401)
    assert_problem(client.post(TOKEN, data={"username": unknown, "password": PASSWORD}), 401)
    entries = _entries(client, admin, "user.login_failed", address)
    assert all(e["actor_id"] is None and e["actor_name"] is None for e in entries)
    assert [(e["object_id"], e["detail"]) for e in entries] == [
        (None, {"via": "token", "address": address, "reason": "unknown_user"}),
        (
            disabled.user.id,
            {
                "via": "session",
                "address": address,
                "reason": "disabled",
                "username": disabled.user.username,
            },
        ),
        (
            engineer.user.id,
            {
                "via": "token",
                "address": address,
                "reason": "wrong_password",
                "username": engineer.user.username,
            },
        ),
    ]
    # A name that matches nobody may be a password typed in the wrong field: never kept.
    assert unknown not in str(entries)
    assert "not the password" not in str(entries) and PASSWORD not in str(entries)


def test_refused_attempts_write_nothing(caller: tuple[StrictClient, str], admin: Actor) -> None:
    client, address = caller
    # A new user name each time, so that only the address's bucket (3 a minute) applies:
    # what an attacker filling the table from one address would do.
    statuses = [
        client.post(
            TOKEN, data={"username": f"guess-{secrets.token_hex(4)}", "password": "x"}
        ).status_code
        for _ in range(6)
    ]
    assert statuses == [401, 401, 401, 429, 429, 429]
    assert len(_entries(client, admin, "user.login_failed", address)) == 3
