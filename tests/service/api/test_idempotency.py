from __future__ import annotations

import uuid
from datetime import UTC, datetime, timedelta

import pytest
from fastapi import FastAPI
from sqlalchemy import func, select, update

from roadload import DEFAULT_VEHICLE, reference_document
from roadload_service.api.errors import ProblemError
from roadload_service.api.idempotency import Idempotency
from roadload_service.api.models import IdempotencyKey

from .conftest import Actor, StrictClient, assert_problem


def _dataset() -> dict[str, object]:
    data: dict[str, object] = reference_document()["regions"]["B"]
    return data


def test_region_creation_replays_status_body_and_location(
    client: StrictClient, admin: Actor
) -> None:
    body = {"name": f"I-{uuid.uuid4().hex[:8]}", "dataset": _dataset()}
    headers = {**admin.headers, "Idempotency-Key": uuid.uuid4().hex}
    first = client.post("/api/v1/regions", json=body, headers=headers)
    second = client.post("/api/v1/regions", json=body, headers=headers)
    assert first.status_code == second.status_code == 201
    assert first.json() == second.json()
    assert first.headers["location"] == second.headers["location"]
    # Without the key the same body is a new request: the name is taken now.
    assert_problem(client.post("/api/v1/regions", json=body, headers=admin.headers), 409)


def test_same_key_on_another_route_is_independent(client: StrictClient, admin: Actor) -> None:
    key = uuid.uuid4().hex
    headers = {**admin.headers, "Idempotency-Key": key}
    region = client.post(
        "/api/v1/regions",
        json={"name": f"I-{uuid.uuid4().hex[:8]}", "dataset": _dataset()},
        headers=headers,
    ).json()
    version = client.post(
        f"/api/v1/regions/{region['id']}/versions",
        json={"reason": "r", "dataset": _dataset()},
        headers=headers,
    )
    assert version.status_code == 201 and version.json()["number"] == 2


def test_key_in_progress_is_409_and_released_key_is_free(app: FastAPI, admin: Actor) -> None:
    factory = app.state.sessionmaker
    key = uuid.uuid4().hex
    with factory() as s1, factory() as s2, factory() as s3, factory() as s4:
        first = Idempotency(s1, admin.id, "POST /x", key)
        assert first.begin("fp") is None  # claimed, no response yet
        with pytest.raises(ProblemError) as info:
            Idempotency(s2, admin.id, "POST /x", key).begin("fp")
        assert info.value.status == 409
        first.release()
        with factory() as session:
            count = session.scalar(
                select(func.count()).select_from(IdempotencyKey).where(IdempotencyKey.key == key)
            )
        assert count == 0
        second = Idempotency(s3, admin.id, "POST /x", key)
        assert second.begin("fp") is None
        response = second.respond(201, {"ok": True}, "/x/1")
        assert response.status_code == 201
        replay = Idempotency(s4, admin.id, "POST /x", key).begin("fp")
        assert replay is not None and replay.status_code == 201
        assert replay.headers["location"] == "/x/1" and replay.body == b'{"ok":true}'


def test_a_claim_whose_request_died_says_so_and_is_not_run_again(
    app: FastAPI, admin: Actor
) -> None:
    factory = app.state.sessionmaker
    key = uuid.uuid4().hex
    with factory() as s1, factory() as s2, factory() as s3:
        assert Idempotency(s1, admin.id, "POST /x", key).begin("fp") is None  # never responds
        with pytest.raises(ProblemError) as info:
            Idempotency(s2, admin.id, "POST /x", key).begin("fp")
        assert info.value.status == 409 and "in progress" in info.value.detail
        assert info.value.headers == {"Retry-After": "2"}
        # Eleven minutes later, no response has come: the server that ran it is gone.
        s3.execute(
            update(IdempotencyKey)
            .where(IdempotencyKey.key == key)
            .values(created_at=datetime.now(UTC) - timedelta(minutes=11))
        )
        s3.commit()
        with pytest.raises(ProblemError) as info:
            Idempotency(s3, admin.id, "POST /x", key).begin("fp")
        assert info.value.status == 409 and "never finished" in info.value.detail


def test_overlong_key_is_422(client: StrictClient, admin: Actor) -> None:
    headers = {**admin.headers, "Idempotency-Key": "k" * 300}
    response = client.post("/api/v1/regions", json={}, headers=headers)
    assert_problem(response, 422, "Idempotency-Key")


def test_keys_past_their_retention_are_purged_by_the_sweeper(
    app: FastAPI, client: StrictClient, engineer: Actor
) -> None:
    from roadload_service.api.idempotency import KEY_TTL
    from roadload_service.settings import Settings
    from roadload_service.sweeper import sweep_orphans

    keys = {age: f"purge-{age}-{uuid.uuid4().hex}" for age in ("old", "young")}
    for key in keys.values():
        name = f"v-{uuid.uuid4().hex[:8]}"
        response = client.post(
            "/api/v1/vehicles",
            json={"name": name, **DEFAULT_VEHICLE.to_dict()},
            headers={**engineer.headers, "Idempotency-Key": key},
        )
        assert response.status_code == 201, response.text
    factory = app.state.sessionmaker
    with factory() as session:
        session.execute(
            update(IdempotencyKey)
            .where(IdempotencyKey.key == keys["old"])
            .values(created_at=datetime.now(UTC) - KEY_TTL - timedelta(minutes=1))
        )
        session.commit()
    settings: Settings = app.state.settings
    # Files young enough are never swept: only the rows are at stake here.
    sweep_orphans(factory, settings, min_age_s=1e9)
    with factory() as session:
        query = select(IdempotencyKey.key).where(IdempotencyKey.key.in_(keys.values()))
        left = set(session.scalars(query))
    assert left == {keys["young"]}
