from __future__ import annotations

import threading
import uuid
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime, timedelta
from pathlib import Path

import jwt
from fastapi import FastAPI
from sqlalchemy import Engine
from sqlalchemy.orm import Session

from roadload_service.api.deps import SESSION_COOKIE
from roadload_service.api.limits import FULL_AFTER
from roadload_service.api.models import RateBucket
from roadload_service.auth.models import ApiKey, EventStream, RevokedToken, Role, User
from roadload_service.auth.tokens import create_token, decode_token, new_csrf_token, signing_key
from roadload_service.settings import Settings
from roadload_service.sweeper import sweep_orphans

from .conftest import PASSWORD, Actor, StrictClient, assert_problem, make_actor

HOUR = timedelta(hours=1)


def test_health_is_public(client: StrictClient) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz")
    assert ready.status_code == 200, ready.text
    assert ready.json()["checks"] == {"database": "ok", "broker": "ok"}


def test_anonymous_gets_401_problem(client: StrictClient) -> None:
    response = client.get("/api/v1/auth/me")
    assert_problem(response, 401, "authentication required")
    assert response.headers["www-authenticate"] == "Bearer"


def test_unknown_route_is_a_404_problem(client: StrictClient) -> None:
    assert_problem(client.get("/api/v1/nope"), 404)


def test_password_token_flow(client: StrictClient, engineer: Actor) -> None:
    response = client.post(
        "/api/v1/auth/token", data={"username": engineer.user.username, "password": PASSWORD}
    )
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["token_type"] == "bearer"
    me = client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {body['access_token']}"})
    assert me.json()["id"] == engineer.id
    assert me.json()["scope"] == "write" and me.json()["via"] == "token"
    assert "password_hash" not in me.text


def test_wrong_password_is_401(client: StrictClient, engineer: Actor) -> None:
    response = client.post(
        "/api/v1/auth/token", data={"username": engineer.user.username, "password": "wrong"}
    )
    assert_problem(response, 401, "incorrect")
    response = client.post("/api/v1/auth/token", data={"username": "ghost", "password": "x"})
    assert_problem(response, 401, "incorrect")


def test_token_form_validation_is_422(client: StrictClient) -> None:
    body = assert_problem(client.post("/api/v1/auth/token", data={"username": "x"}), 422)
    assert any(e["loc"] == "body.password" for e in body["errors"])


def test_expired_token_is_401(client: StrictClient, settings: Settings, viewer: Actor) -> None:
    token = create_token(settings, viewer.id, lifetime=timedelta(seconds=-5))
    response = client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {token}"})
    assert_problem(response, 401, "expired")


def test_token_signed_otherwise_or_with_none_alg_is_401(
    client: StrictClient, settings: Settings, viewer: Actor
) -> None:
    exp = int((datetime.now(UTC) + timedelta(hours=1)).timestamp())
    claims = {"sub": str(viewer.id), "exp": exp, "kind": "access"}
    forged = jwt.encode(claims, "not-the-key", algorithm="HS256")
    unsigned = jwt.encode(claims, None, algorithm="none")
    hs512 = jwt.encode(claims, signing_key(settings), algorithm="HS512")
    for token in (forged, unsigned, hs512, "garbage"):
        response = client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {token}"})
        assert_problem(response, 401, "invalid token")


def test_disabled_user_is_401(client: StrictClient, engine: Engine, settings: Settings) -> None:
    actor = make_actor(engine, settings, Role.ENGINEER, disabled=True)
    assert_problem(client.get("/api/v1/auth/me", headers=actor.headers), 401, "disabled")
    response = client.post(
        "/api/v1/auth/token", data={"username": actor.user.username, "password": PASSWORD}
    )
    assert_problem(response, 401)


def test_signing_key_is_persisted(settings: Settings) -> None:
    path = settings.data_dir / "secret_key"
    assert signing_key(settings) == signing_key(settings) == path.read_text().strip()
    assert path.stat().st_mode & 0o777 == 0o600


def test_processes_starting_together_agree_on_one_signing_key(tmp_path: Path) -> None:
    # API processes (`roadload api --processes N`) start at once on a fresh data directory:
    # every one must end up with the same key, and no draft file is left behind.
    settings = Settings(data_dir=tmp_path / "fresh", database_url="sqlite://")
    barrier = threading.Barrier(8)

    def generate() -> str:
        barrier.wait()
        return signing_key(settings)

    with ThreadPoolExecutor(8) as pool:
        keys = set(pool.map(lambda _: generate(), range(8)))
    assert len(keys) == 1 and len(keys.pop()) >= 32
    assert [p.name for p in (tmp_path / "fresh").iterdir()] == ["secret_key"]


def test_cookie_session_and_csrf(client: StrictClient, engineer: Actor) -> None:
    response = client.post(
        "/api/v1/auth/session",
        json={"username": engineer.user.username, "password": PASSWORD},
    )
    assert response.status_code == 200, response.text
    csrf = response.json()["csrf_token"]
    cookie = response.headers["set-cookie"]
    assert f"{SESSION_COOKIE}=" in cookie
    assert "HttpOnly" in cookie and "SameSite=strict" in cookie.replace("Strict", "strict")
    # The cookie authenticates reads on its own.
    me = client.get("/api/v1/auth/me")
    assert me.json()["via"] == "cookie" and me.json()["id"] == engineer.id
    # State-changing requests need the CSRF header, and the right one.
    body = {"name": "k", "scope": "read"}
    assert_problem(client.post("/api/v1/api-keys", json=body), 403, "X-CSRF-Token")
    wrong = client.post("/api/v1/api-keys", json=body, headers={"X-CSRF-Token": "nope"})
    assert_problem(wrong, 403, "X-CSRF-Token")
    ok = client.post("/api/v1/api-keys", json=body, headers={"X-CSRF-Token": csrf})
    assert ok.status_code == 201, ok.text
    # Logging out clears the cookie.
    out = client.post("/api/v1/auth/logout", headers={"X-CSRF-Token": csrf})
    assert out.status_code == 204
    assert_problem(client.get("/api/v1/auth/me"), 401)


def test_session_sign_in_by_form_and_bad_credentials(client: StrictClient, viewer: Actor) -> None:
    form = {"username": viewer.user.username, "password": PASSWORD}
    assert client.post("/api/v1/auth/session", data=form).status_code == 200
    client.cookies.clear()
    bad = client.post(
        "/api/v1/auth/session", json={"username": viewer.user.username, "password": "no"}
    )
    assert_problem(bad, 401)
    assert "set-cookie" not in bad.headers
    assert_problem(client.post("/api/v1/auth/session", json={"username": "x"}), 422, "password")
    assert_problem(client.post("/api/v1/auth/session", content=b"x"), 415)


def _issue_key(client: StrictClient, actor: Actor, **body: object) -> dict[str, object]:
    response = client.post("/api/v1/api-keys", json={"name": "ci", **body}, headers=actor.headers)
    assert response.status_code == 201, response.text
    assert response.headers["location"].endswith(f"/api-keys/{response.json()['id']}")
    result: dict[str, object] = response.json()
    return result


def test_api_key_acts_as_owner_within_scope(
    client: StrictClient, engine: Engine, engineer: Actor
) -> None:
    read = _issue_key(client, engineer, scope="read")
    write = _issue_key(client, engineer, scope="write")
    assert str(read["key"]).startswith("rl_")
    me = client.get("/api/v1/auth/me", headers={"X-API-Key": str(read["key"])})
    assert me.json()["scope"] == "read" and me.json()["via"] == "api_key"
    # Also accepted as a bearer token.
    me = client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {write['key']}"})
    assert me.json()["scope"] == "write"
    # A key cannot mint keys at all (test_api_keys_cannot_manage_keys); an engineer cannot
    # hold an admin key.
    response = client.post(
        "/api/v1/api-keys",
        json={"name": "x", "scope": "write"},
        headers={"X-API-Key": str(read["key"])},
    )
    assert_problem(response, 403, "API keys cannot")
    response = client.post(
        "/api/v1/api-keys", json={"name": "x", "scope": "admin"}, headers=engineer.headers
    )
    assert_problem(response, 403, "admin")
    # last_used_at was recorded; the listing never shows secrets.
    with Session(engine) as session:
        key = session.get(ApiKey, read["id"])
        assert key is not None and key.last_used_at is not None
    listing = client.get("/api/v1/api-keys", headers=engineer.headers)
    assert listing.json()["total"] == 2
    assert str(read["key"]) not in listing.text and "key_hash" not in listing.text


def test_revoked_and_expired_keys_are_401(
    client: StrictClient, engine: Engine, engineer: Actor, other_engineer: Actor
) -> None:
    key = _issue_key(client, engineer)
    headers = {"X-API-Key": str(key["key"])}
    assert client.get("/api/v1/auth/me", headers=headers).status_code == 200
    # Another engineer cannot see or revoke it.
    assert_problem(
        client.delete(f"/api/v1/api-keys/{key['id']}", headers=other_engineer.headers), 404
    )
    revoked = client.delete(f"/api/v1/api-keys/{key['id']}", headers=engineer.headers)
    assert revoked.json()["revoked_at"] is not None
    assert_problem(client.get("/api/v1/auth/me", headers=headers), 401, "revoked")

    soon = (datetime.now(UTC) + timedelta(hours=1)).isoformat()
    expiring = _issue_key(client, engineer, expires_at=soon)
    with Session(engine) as session:
        row = session.get(ApiKey, expiring["id"])
        assert row is not None
        row.expires_at = datetime.now(UTC) - timedelta(seconds=1)
        session.commit()
    response = client.get("/api/v1/auth/me", headers={"X-API-Key": str(expiring["key"])})
    assert_problem(response, 401, "expired")
    assert_problem(client.get("/api/v1/auth/me", headers={"X-API-Key": "rl_unknown"}), 401)
    past = (datetime.now(UTC) - timedelta(hours=1)).isoformat()
    response = client.post(
        "/api/v1/api-keys", json={"name": "x", "expires_at": past}, headers=engineer.headers
    )
    assert_problem(response, 422, "future")


def test_admin_manages_anyones_keys(client: StrictClient, admin: Actor, engineer: Actor) -> None:
    key = _issue_key(client, admin, owner_id=engineer.id, scope="write")
    assert key["owner_id"] == engineer.id
    assert (
        client.get("/api/v1/auth/me", headers={"X-API-Key": str(key["key"])}).json()["id"]
        == engineer.id
    )
    listing = client.get(f"/api/v1/api-keys?owner_id={engineer.id}", headers=admin.headers)
    assert [k["id"] for k in listing.json()["items"]] == [key["id"]]
    assert_problem(
        client.get(f"/api/v1/api-keys?owner_id={admin.id}", headers=engineer.headers), 403
    )
    response = client.delete(f"/api/v1/api-keys/{key['id']}", headers=admin.headers)
    assert response.status_code == 200
    admin_key = _issue_key(client, admin, scope="admin")
    me = client.get("/api/v1/auth/me", headers={"X-API-Key": str(admin_key["key"])})
    assert me.json()["scope"] == "admin"


def test_admin_key_of_a_demoted_admin_loses_its_rights(
    client: StrictClient, engine: Engine, admin: Actor
) -> None:
    key = _issue_key(client, admin, scope="admin")
    with Session(engine) as session:
        user = session.get(User, admin.id)
        assert user is not None
        user.role = Role.VIEWER.value
        session.commit()
    me = client.get("/api/v1/auth/me", headers={"X-API-Key": str(key["key"])})
    assert me.json()["scope"] == "read"


# -- signing out revokes the token server-side ---------------------------------------------------
def _sign_in(client: StrictClient, actor: Actor) -> tuple[str, str]:
    """Start a browser session; return its cookie value and CSRF token."""
    response = client.post(
        "/api/v1/auth/session", json={"username": actor.user.username, "password": PASSWORD}
    )
    assert response.status_code == 200, response.text
    cookie = client.cookies.get(SESSION_COOKIE)
    assert cookie
    return cookie, str(response.json()["csrf_token"])


def test_logout_revokes_the_session_and_a_copied_cookie_is_401(
    app: FastAPI, engine: Engine, settings: Settings, engineer: Actor
) -> None:
    with StrictClient(app) as browser, StrictClient(app) as other_tab:
        cookie, csrf = _sign_in(browser, engineer)
        kept, _ = _sign_in(other_tab, engineer)  # a second session of the same user
        out = browser.post("/api/v1/auth/logout", headers={"X-CSRF-Token": csrf})
        assert out.status_code == 204
        assert f'{SESSION_COOKIE}=""' in out.headers["set-cookie"]
        # Someone who copied the cookie replays it, for reads and (with the CSRF token) writes.
        with StrictClient(app, cookies={SESSION_COOKIE: cookie}) as thief:
            assert_problem(thief.get("/api/v1/auth/me"), 401, "signed out")
            body = {"name": "stolen", "scope": "read"}
            response = thief.post("/api/v1/api-keys", json=body, headers={"X-CSRF-Token": csrf})
            assert_problem(response, 401, "signed out")
            assert_problem(thief.post("/api/v1/auth/logout", headers={"X-CSRF-Token": csrf}), 401)
        # Only that session ended: the other one (another csrf, another id) goes on.
        assert other_tab.get("/api/v1/auth/me").json()["id"] == engineer.id
    # The table holds the token's id and expiry, not the token.
    claims = decode_token(settings, cookie)
    with Session(engine) as session:
        row = session.get(RevokedToken, claims.token_id)
        assert row is not None and row.user_id == engineer.id
        assert row.expires_at == claims.expires_at
        assert session.get(RevokedToken, decode_token(settings, kept).token_id) is None


def test_logout_revokes_a_bearer_token_but_not_an_api_key(
    client: StrictClient, engine: Engine, settings: Settings
) -> None:
    engineer = make_actor(engine, settings, Role.ENGINEER)
    other_token = {"Authorization": f"Bearer {create_token(settings, engineer.id)}"}
    key = {"X-API-Key": str(_issue_key(client, engineer)["key"])}
    # A key is shared by a system's callers and has its own revocation (DELETE /api-keys/{id}):
    # signing out with it ends nothing.
    assert client.post("/api/v1/auth/logout", headers=key).status_code == 204
    assert client.get("/api/v1/auth/me", headers=key).status_code == 200
    # The bearer token signed out with is refused from then on; the user's others go on.
    assert client.post("/api/v1/auth/logout", headers=engineer.headers).status_code == 204
    assert_problem(client.get("/api/v1/auth/me", headers=engineer.headers), 401, "revoked")
    assert client.get("/api/v1/auth/me", headers=other_token).status_code == 200
    assert client.get("/api/v1/auth/me", headers=key).status_code == 200
    claims = decode_token(settings, engineer.headers["Authorization"].removeprefix("Bearer "))
    with Session(engine) as session:
        row = session.get(RevokedToken, claims.token_id)
        assert row is not None and row.expires_at == claims.expires_at


def test_a_session_signed_before_tokens_had_an_id_is_revoked_by_its_csrf_hash(
    app: FastAPI, settings: Settings, viewer: Actor
) -> None:
    csrf = new_csrf_token()
    exp = int((datetime.now(UTC) + timedelta(hours=1)).timestamp())
    claims = {"sub": str(viewer.id), "exp": exp, "kind": "session", "csrf": csrf}
    old = jwt.encode(claims, signing_key(settings), algorithm="HS256")  # no jti
    with StrictClient(app, cookies={SESSION_COOKIE: old}) as browser:
        assert browser.get("/api/v1/auth/me").json()["via"] == "cookie"
        assert (
            browser.post("/api/v1/auth/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
        )
    with StrictClient(app, cookies={SESSION_COOKIE: old}) as thief:
        assert_problem(thief.get("/api/v1/auth/me"), 401, "signed out")


def test_tokens_carry_distinct_ids_and_a_bad_id_is_401(
    client: StrictClient, settings: Settings, viewer: Actor
) -> None:
    first, second = create_token(settings, viewer.id), create_token(settings, viewer.id)
    ids = {decode_token(settings, t).token_id for t in (first, second)}
    assert len(ids) == 2 and None not in ids
    exp = int((datetime.now(UTC) + timedelta(hours=1)).timestamp())
    for jti in (7, "", "x" * 65):
        claims = {"sub": str(viewer.id), "exp": exp, "kind": "access", "jti": jti}
        token = jwt.encode(claims, signing_key(settings), algorithm="HS256")
        response = client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {token}"})
        assert_problem(response, 401, "invalid token")


def test_the_sweeper_purges_expired_revocations_and_full_buckets(
    app: FastAPI, settings: Settings, viewer: Actor
) -> None:
    now = datetime.now(UTC)
    tag = uuid.uuid4().hex[:12]
    factory = app.state.sessionmaker
    with factory() as session:
        session.add_all(
            [
                RevokedToken(token_id=f"gone-{tag}", user_id=viewer.id, expires_at=now - HOUR),
                RevokedToken(token_id=f"live-{tag}", user_id=viewer.id, expires_at=now + HOUR),
                RateBucket(key=f"t:idle-{tag}", tokens=0.0, updated_at=now - 2 * FULL_AFTER),
                RateBucket(key=f"t:busy-{tag}", tokens=0.0, updated_at=now),
                # Leases of event streams: one of an API process that died, one live.
                EventStream(id=f"gone-{tag}", user_id=viewer.id, expires_at=now - HOUR),
                EventStream(id=f"live-{tag}", user_id=viewer.id, expires_at=now + HOUR),
            ]
        )
        session.commit()
    # Files young enough are never swept: only the rows are at stake here.
    sweep_orphans(factory, settings, min_age_s=1e9)
    with factory() as session:
        assert session.get(RevokedToken, f"gone-{tag}") is None
        assert session.get(RevokedToken, f"live-{tag}") is not None
        assert session.get(RateBucket, f"t:idle-{tag}") is None
        assert session.get(RateBucket, f"t:busy-{tag}") is not None
        assert session.get(EventStream, f"gone-{tag}") is None
        assert session.get(EventStream, f"live-{tag}") is not None


def test_a_new_tab_reads_its_sessions_csrf_token(
    app: FastAPI, client: StrictClient, engineer: Actor
) -> None:
    with StrictClient(app) as browser:
        cookie, csrf = _sign_in(browser, engineer)
        # A new tab has the cookie, not the token the sign-in returned to the first tab.
        with StrictClient(app, cookies={SESSION_COOKIE: cookie}) as tab:
            got = tab.get("/api/v1/auth/session")
            assert got.status_code == 200, got.text
            assert got.json()["csrf_token"] == csrf
            assert got.json()["user"]["id"] == engineer.id
            out = tab.post("/api/v1/auth/logout", headers={"X-CSRF-Token": csrf})
            assert out.status_code == 204
        # Signed out: the cookie gives no token any more.
        with StrictClient(app, cookies={SESSION_COOKIE: cookie}) as late:
            assert_problem(late.get("/api/v1/auth/session"), 401, "signed out")
    # Bearer tokens and API keys have no CSRF token to read.
    assert_problem(client.get("/api/v1/auth/session", headers=engineer.headers), 400, "token")
    assert_problem(client.get("/api/v1/auth/session"), 401)


# -- key management is a signed-in write (issue 10) ----------------------------------------------
def test_api_keys_cannot_manage_keys(
    app: FastAPI, client: StrictClient, engineer: Actor, admin: Actor, viewer: Actor
) -> None:
    # A short-lived read key once minted a key with no expiry and revoked its owner's write key.
    soon = (datetime.now(UTC) + timedelta(minutes=5)).isoformat()
    keys = {
        "read": _issue_key(client, engineer, scope="read", expires_at=soon),
        "write": _issue_key(client, engineer, scope="write"),
        "admin": _issue_key(client, admin, scope="admin"),
    }
    target = _issue_key(client, engineer, scope="write")
    for scope, key in keys.items():
        for headers in ({"X-API-Key": str(key["key"])}, {"Authorization": f"Bearer {key['key']}"}):
            calls = [
                client.post(
                    "/api/v1/api-keys", json={"name": "m", "scope": "read"}, headers=headers
                ),
                client.delete(f"/api/v1/api-keys/{target['id']}", headers=headers),
                client.get("/api/v1/api-keys", headers=headers),
                client.get(f"/api/v1/api-keys/{target['id']}", headers=headers),
            ]
            for response in calls:
                body = assert_problem(response, 403, "API keys cannot issue, list or revoke")
                assert "sign in" in body["detail"], scope
    # Nothing was minted or revoked: the target still works and the owner still has 3 keys.
    assert (
        client.get("/api/v1/auth/me", headers={"X-API-Key": str(target["key"])}).status_code == 200
    )
    assert client.get("/api/v1/api-keys", headers=engineer.headers).json()["total"] == 3
    # A signed-in viewer can list (their own) but not issue: issuing is a write.
    assert client.get("/api/v1/api-keys", headers=viewer.headers).status_code == 200
    body = {"name": "v", "scope": "read"}
    response = client.post("/api/v1/api-keys", json=body, headers=viewer.headers)
    assert_problem(response, 403, "write access required")
    # A signed-in engineer does it by bearer token (above) and by browser session (with CSRF).
    with StrictClient(app) as browser:
        _, csrf = _sign_in(browser, engineer)
        made = browser.post("/api/v1/api-keys", json=body, headers={"X-CSRF-Token": csrf})
        assert made.status_code == 201, made.text
        gone = browser.delete(f"/api/v1/api-keys/{target['id']}", headers={"X-CSRF-Token": csrf})
        assert gone.status_code == 200 and gone.json()["revoked_at"] is not None


# -- a password reset, a disable or a role change ends sessions and tokens (issue 10) -------------
def _bearer(client: StrictClient, username: str, password: str = PASSWORD) -> dict[str, str]:
    response = client.post("/api/v1/auth/token", data={"username": username, "password": password})
    assert response.status_code == 200, response.text
    return {"Authorization": f"Bearer {response.json()['access_token']}"}


def _patch_user(client: StrictClient, admin: Actor, user_id: int, **change: object) -> None:
    response = client.patch(f"/api/v1/users/{user_id}", json=change, headers=admin.headers)
    assert response.status_code == 200, response.text


def _engineer_with_token_and_key(
    client: StrictClient, engine: Engine, settings: Settings
) -> tuple[Actor, dict[str, str], dict[str, str]]:
    """A new engineer, a bearer token from /auth/token and a write key of theirs."""
    engineer = make_actor(engine, settings, Role.ENGINEER)
    token = _bearer(client, engineer.user.username)
    key = {"X-API-Key": str(_issue_key(client, engineer, scope="write")["key"])}
    return engineer, token, key


def _epoch(engine: Engine, user_id: int) -> int:
    with Session(engine) as session:
        user = session.get(User, user_id)
        assert user is not None
        return user.session_epoch


def test_a_password_reset_ends_every_session_and_token(
    app: FastAPI, client: StrictClient, engine: Engine, settings: Settings, admin: Actor
) -> None:
    engineer = make_actor(engine, settings, Role.ENGINEER)
    name = engineer.user.username
    token = _bearer(client, name)
    key = {"X-API-Key": str(_issue_key(client, engineer, scope="write")["key"])}
    with StrictClient(app) as browser:
        _sign_in(browser, engineer)
        assert browser.get("/api/v1/auth/me").status_code == 200
        _patch_user(client, admin, engineer.id, password="a new password, long enough")
        # Every token signed before: from /auth/token, the fixture's, the browser's session.
        for headers in (token, engineer.headers):
            assert_problem(
                client.get("/api/v1/auth/me", headers=headers), 401, "signed out everywhere"
            )
        assert_problem(browser.get("/api/v1/auth/me"), 401, "password, role or access changed")
    # Signing in again with the new password works; the old one is refused.
    assert (
        client.get(
            "/api/v1/auth/me", headers=_bearer(client, name, "a new password, long enough")
        ).status_code
        == 200
    )
    assert_problem(
        client.post("/api/v1/auth/token", data={"username": name, "password": PASSWORD}), 401
    )
    # API keys are not sessions: a reset does not revoke them (DELETE /api-keys does).
    assert client.get("/api/v1/auth/me", headers=key).status_code == 200
    entries = client.get(
        "/api/v1/audit",
        params={"object_id": engineer.id, "action": "user.update"},
        headers=admin.headers,
    ).json()["items"]
    assert entries[0]["detail"]["changes"] == {"password": "changed", "sessions_ended": True}


def test_disabling_ends_sessions_and_stops_keys(
    client: StrictClient, engine: Engine, settings: Settings, admin: Actor
) -> None:
    engineer, token, key = _engineer_with_token_and_key(client, engine, settings)
    before = _epoch(engine, engineer.id)
    _patch_user(client, admin, engineer.id, disabled=True)
    assert _epoch(engine, engineer.id) == before + 1
    for headers in (token, engineer.headers, key, {"Authorization": f"Bearer {key['X-API-Key']}"}):
        assert_problem(client.get("/api/v1/auth/me", headers=headers), 401, "disabled")
    # Enabling again does not bring the old sessions back (their epoch has passed) and moves
    # the epoch no further; the keys, never revoked, work again.
    _patch_user(client, admin, engineer.id, disabled=False)
    assert _epoch(engine, engineer.id) == before + 1
    assert_problem(client.get("/api/v1/auth/me", headers=token), 401, "signed out everywhere")
    assert client.get("/api/v1/auth/me", headers=key).status_code == 200
    assert (
        client.get("/api/v1/auth/me", headers=_bearer(client, engineer.user.username)).status_code
        == 200
    )


def test_a_role_change_ends_sessions_and_caps_the_users_keys(
    client: StrictClient, engine: Engine, settings: Settings, admin: Actor
) -> None:
    engineer, token, key = _engineer_with_token_and_key(client, engine, settings)
    _patch_user(client, admin, engineer.id, role="viewer")
    assert_problem(client.get("/api/v1/auth/me", headers=token), 401, "signed out everywhere")
    # The write key now acts with the owner's new role: reads yes, writes no.
    me = client.get("/api/v1/auth/me", headers=key).json()
    assert me["scope"] == "read" and me["role"] == "viewer"
    # (Refused before the body is looked at, so an empty one does.)
    assert_problem(client.post("/api/v1/vehicles", json={}, headers=key), 403, "grants read")
    # A fresh sign-in carries the new role; promoting back gives the key its scope again.
    fresh = _bearer(client, engineer.user.username)
    assert client.get("/api/v1/auth/me", headers=fresh).json()["scope"] == "read"
    _patch_user(client, admin, engineer.id, role="engineer")
    assert_problem(client.get("/api/v1/auth/me", headers=fresh), 401, "signed out everywhere")
    assert client.get("/api/v1/auth/me", headers=key).json()["scope"] == "write"
    # A change that changes nothing (the same role) ends nothing.
    again = _bearer(client, engineer.user.username)
    _patch_user(client, admin, engineer.id, role="engineer")
    assert client.get("/api/v1/auth/me", headers=again).status_code == 200


def test_an_admin_resetting_their_own_password_signs_themselves_out(
    client: StrictClient, engine: Engine, settings: Settings
) -> None:
    admin = make_actor(engine, settings, Role.ADMIN)
    _patch_user(client, admin, admin.id, password="another long admin password")
    assert_problem(
        client.get("/api/v1/auth/me", headers=admin.headers), 401, "signed out everywhere"
    )


def test_a_token_with_a_malformed_epoch_is_401(
    client: StrictClient, settings: Settings, viewer: Actor
) -> None:
    exp = int((datetime.now(UTC) + timedelta(hours=1)).timestamp())
    for epoch in ("0", -1, True, 1.5):
        claims = {"sub": str(viewer.id), "exp": exp, "kind": "access", "jti": "j", "epoch": epoch}
        token = jwt.encode(claims, signing_key(settings), algorithm="HS256")
        response = client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {token}"})
        assert_problem(response, 401, "invalid token")
    # A token signed before tokens carried an epoch counts as epoch 0, the users' first.
    claims = {"sub": str(viewer.id), "exp": exp, "kind": "access", "jti": "old"}
    token = jwt.encode(claims, signing_key(settings), algorithm="HS256")
    assert (
        client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {token}"}).status_code
        == 200
    )


# -- signing out is audited (issue 10) -----------------------------------------------------------
def test_sign_out_writes_an_audit_entry(
    app: FastAPI, client: StrictClient, engine: Engine, settings: Settings, admin: Actor
) -> None:
    engineer = make_actor(engine, settings, Role.ENGINEER)
    key = {"X-API-Key": str(_issue_key(client, engineer, scope="read")["key"])}
    with StrictClient(app) as browser:
        _, csrf = _sign_in(browser, engineer)
        assert (
            browser.post("/api/v1/auth/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
        )
    assert client.post("/api/v1/auth/logout", headers=engineer.headers).status_code == 204
    assert client.post("/api/v1/auth/logout", headers=key).status_code == 204
    params = {"actor_id": engineer.id, "action": "user.logout"}
    entries = client.get("/api/v1/audit", params=params, headers=admin.headers).json()["items"]
    # Newest first: the key (nothing revoked), the bearer token, the browser session.
    assert [(e["object_type"], e["object_id"]) for e in entries] == [("user", engineer.id)] * 3
    assert [e["detail"] for e in entries] == [
        {"via": "api_key", "token_revoked": False},
        {"via": "token", "token_revoked": True},
        {"via": "cookie", "token_revoked": True},
    ]
