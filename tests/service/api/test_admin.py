from __future__ import annotations

import uuid
from datetime import UTC, datetime, timedelta
from urllib.parse import quote

from .conftest import PASSWORD, Actor, StrictClient, assert_problem


def _new_user(client: StrictClient, admin: Actor, role: str = "viewer") -> dict[str, object]:
    body = {"username": f"u-{uuid.uuid4().hex[:8]}", "password": PASSWORD, "role": role}
    response = client.post("/api/v1/users", json=body, headers=admin.headers)
    assert response.status_code == 201, response.text
    assert response.headers["location"] == f"/api/v1/users/{response.json()['id']}"
    assert "password" not in response.text
    user: dict[str, object] = response.json()
    return user


def test_user_lifecycle(client: StrictClient, admin: Actor) -> None:
    user = _new_user(client, admin)
    url = f"/api/v1/users/{user['id']}"
    assert client.get(url, headers=admin.headers).json() == user
    promoted = client.patch(url, json={"role": "engineer"}, headers=admin.headers)
    assert promoted.json()["role"] == "engineer"
    # The new user signs in, then is disabled and locked out.
    token = client.post(
        "/api/v1/auth/token", data={"username": user["username"], "password": PASSWORD}
    ).json()["access_token"]
    headers = {"Authorization": f"Bearer {token}"}
    assert client.get("/api/v1/auth/me", headers=headers).json()["scope"] == "write"
    assert client.patch(url, json={"disabled": True}, headers=admin.headers).json()["disabled"]
    assert_problem(client.get("/api/v1/auth/me", headers=headers), 401, "disabled")
    listing = client.get("/api/v1/users?limit=500", headers=admin.headers).json()
    assert user["id"] in [u["id"] for u in listing["items"]]
    assert "password_hash" not in str(listing)
    # Every admin action is audited.
    audit = client.get(
        f"/api/v1/audit?object_type=user&object_id={user['id']}&actor_id={admin.id}",
        headers=admin.headers,
    ).json()
    assert [e["action"] for e in audit["items"]] == ["user.update", "user.update", "user.create"]
    assert all(e["actor_id"] == admin.id for e in audit["items"])


def test_user_validation_and_conflicts(client: StrictClient, admin: Actor) -> None:
    user = _new_user(client, admin)
    again = {"username": user["username"], "password": PASSWORD}
    assert_problem(client.post("/api/v1/users", json=again, headers=admin.headers), 409, "taken")
    short = {"username": "shorty", "password": "x"}
    body = assert_problem(client.post("/api/v1/users", json=short, headers=admin.headers), 422)
    assert body["errors"][0]["loc"] == "body.password"
    assert "x" not in [e.get("input") for e in body["errors"]]  # inputs are not echoed
    bad_role = client.patch(
        f"/api/v1/users/{user['id']}", json={"role": "god"}, headers=admin.headers
    )
    assert_problem(bad_role, 422, "body.role")
    assert_problem(client.get("/api/v1/users/999999", headers=admin.headers), 404, "no user")


def test_admin_cannot_lock_themselves_out(client: StrictClient, admin: Actor) -> None:
    url = f"/api/v1/users/{admin.id}"
    assert_problem(client.patch(url, json={"disabled": True}, headers=admin.headers), 403)
    assert_problem(client.patch(url, json={"role": "viewer"}, headers=admin.headers), 403)


def test_audit_filters(client: StrictClient, admin: Actor) -> None:
    before = datetime.now(UTC) - timedelta(seconds=1)
    user = _new_user(client, admin)
    after = datetime.now(UTC) + timedelta(seconds=1)
    base = f"/api/v1/audit?actor_id={admin.id}&action=user.create"
    window = f"{base}&since={quote(before.isoformat())}&until={quote(after.isoformat())}"
    items = client.get(window, headers=admin.headers).json()["items"]
    assert [e["object_id"] for e in items] == [user["id"]]
    later = f"{base}&since={quote(after.isoformat())}"
    assert client.get(later, headers=admin.headers).json()["items"] == []
    naive = f"{base}&since=2026-01-01T00:00:00"
    assert_problem(client.get(naive, headers=admin.headers), 422, "time zone")
