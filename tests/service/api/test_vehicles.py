from __future__ import annotations

from typing import Any

from roadload import DEFAULT_VEHICLE

from .conftest import Actor, StrictClient, assert_problem

BASE = "/api/v1/vehicles"


def _create(
    client: StrictClient, actor: Actor, name: str = "van", **changes: Any
) -> dict[str, Any]:
    body = {"name": name, **DEFAULT_VEHICLE.to_dict(), **changes}
    response = client.post(BASE, json=body, headers=actor.headers)
    assert response.status_code == 201, response.text
    assert response.headers["location"] == f"{BASE}/{response.json()['id']}"
    result: dict[str, Any] = response.json()
    return result


def test_crud_by_owner(client: StrictClient, engineer: Actor, viewer: Actor) -> None:
    vehicle = _create(client, engineer)
    assert vehicle["owner_id"] == engineer.id and not vehicle["shared"]
    assert vehicle["sprung_mass_kg"] == {"0%": 380.0, "50%": 420.0, "100%": 460.0}
    assert client.get(f"{BASE}/{vehicle['id']}", headers=engineer.headers).json() == vehicle
    patched = client.patch(
        f"{BASE}/{vehicle['id']}", json={"unsprung_mass_kg": 45.0}, headers=engineer.headers
    )
    assert patched.status_code == 200, patched.text
    assert patched.json()["unsprung_mass_kg"] == 45.0
    mine = client.get(f"{BASE}?owner_id={engineer.id}", headers=engineer.headers).json()
    assert [v["id"] for v in mine["items"]] == [vehicle["id"]]
    assert client.delete(f"{BASE}/{vehicle['id']}", headers=engineer.headers).status_code == 204
    assert_problem(client.get(f"{BASE}/{vehicle['id']}", headers=engineer.headers), 404)


def test_invalid_vehicle_is_422_with_roadloads_message(
    client: StrictClient, engineer: Actor
) -> None:
    body = {"name": "bad", **DEFAULT_VEHICLE.to_dict(), "unsprung_mass_kg": -1}
    response = client.post(BASE, json=body, headers=engineer.headers)
    assert_problem(response, 422, "unsprung")
    body = {"name": "bad", **DEFAULT_VEHICLE.to_dict(), "wheels": 4}
    assert_problem(client.post(BASE, json=body, headers=engineer.headers), 422, "unknown key")
    response = client.post(BASE, json={"name": "bad"}, headers=engineer.headers)
    assert_problem(response, 422, "body.sprung_mass_kg")
    vehicle = _create(client, engineer, name="ok")
    response = client.patch(
        f"{BASE}/{vehicle['id']}", json={"tyre_stiffness_n_per_m": 0}, headers=engineer.headers
    )
    assert_problem(response, 422, "tyre")
    # Nothing changed.
    assert client.get(f"{BASE}/{vehicle['id']}", headers=engineer.headers).json() == vehicle


def test_duplicate_name_is_409(client: StrictClient, engineer: Actor) -> None:
    _create(client, engineer, name="twin")
    body = {"name": "twin", **DEFAULT_VEHICLE.to_dict()}
    assert_problem(client.post(BASE, json=body, headers=engineer.headers), 409, "twin")


def test_ownership(
    client: StrictClient, engineer: Actor, other_engineer: Actor, admin: Actor, viewer: Actor
) -> None:
    vehicle = _create(client, engineer)
    url = f"{BASE}/{vehicle['id']}"
    change = {"unsprung_mass_kg": 41.0}
    # Another engineer's private vehicle does not exist for them (as for campaign creation).
    assert_problem(client.patch(url, json=change, headers=other_engineer.headers), 404)
    assert_problem(client.delete(url, headers=other_engineer.headers), 404)
    assert_problem(client.patch(url, json=change, headers=viewer.headers), 403)
    assert client.patch(url, json=change, headers=admin.headers).status_code == 200
    assert client.delete(url, headers=admin.headers).status_code == 204


def test_shared_default_vehicle_is_admin_only(
    client: StrictClient, engineer: Actor, admin: Actor
) -> None:
    listing = client.get(f"{BASE}?limit=500", headers=engineer.headers).json()["items"]
    default = next(v for v in listing if v["shared"] and v["name"] == "default")
    url = f"{BASE}/{default['id']}"
    original = default["unsprung_mass_kg"]
    assert_problem(client.patch(url, json={"unsprung_mass_kg": 1.0}, headers=engineer.headers), 403)
    patched = client.patch(url, json={"unsprung_mass_kg": original}, headers=admin.headers)
    assert patched.status_code == 200
    assert patched.json()["owner_id"] is None


def test_idempotent_create_replays(client: StrictClient, engineer: Actor) -> None:
    body = {"name": "idem", **DEFAULT_VEHICLE.to_dict()}
    headers = {**engineer.headers, "Idempotency-Key": "k-1"}
    first = client.post(BASE, json=body, headers=headers)
    second = client.post(BASE, json=body, headers=headers)
    assert first.status_code == second.status_code == 201
    assert first.json() == second.json()
    assert first.headers["location"] == second.headers["location"]
    assert second.headers["idempotent-replayed"] == "true"
    mine = client.get(f"{BASE}?owner_id={engineer.id}", headers=engineer.headers).json()
    assert mine["total"] == 1
    other = client.post(BASE, json={**body, "name": "other"}, headers=headers)
    assert_problem(other, 422, "different request")


def test_idempotency_key_is_per_user_and_released_on_error(
    client: StrictClient, engineer: Actor, other_engineer: Actor
) -> None:
    body = {"name": "shared-key", **DEFAULT_VEHICLE.to_dict()}
    key = {"Idempotency-Key": "same"}
    a = client.post(BASE, json=body, headers={**engineer.headers, **key})
    b = client.post(BASE, json=body, headers={**other_engineer.headers, **key})
    assert a.status_code == b.status_code == 201 and a.json()["id"] != b.json()["id"]
    # A request that failed does not hold its key: the corrected retry runs.
    bad = {**body, "name": "retry", "unsprung_mass_kg": -1}
    headers = {**engineer.headers, "Idempotency-Key": "retry"}
    assert_problem(client.post(BASE, json=bad, headers=headers), 422)
    good = client.post(BASE, json={**body, "name": "retry"}, headers=headers)
    assert good.status_code == 201


def test_listing_and_reading_follow_the_campaign_creation_rule(
    client: StrictClient, engineer: Actor, other_engineer: Actor, viewer: Actor, admin: Actor
) -> None:
    # Issue 10: every user could list all vehicles while campaign creation hid another user's
    # private one. Now both show the shared vehicles and one's own.
    mine = _create(client, engineer, name="private-van")
    theirs = _create(client, other_engineer, name="their-van")

    def listed(actor: Actor, **query: Any) -> set[int]:
        response = client.get(BASE, params={"limit": 500, **query}, headers=actor.headers)
        assert response.status_code == 200, response.text
        return {v["id"] for v in response.json()["items"]}

    def usable(actor: Actor, vehicle_id: int) -> bool:
        # What campaign creation accepts. The bad override is checked after the vehicle, so
        # nothing is created: a usable vehicle gets the override's 422, a hidden one its own.
        body = {"region": "A", "vehicle_id": vehicle_id, "vehicle_overrides": {"flux": 1.0}}
        response = client.post("/api/v1/campaigns", json=body, headers=actor.headers)
        assert response.status_code in (404, 422), response.text
        return f"no vehicle {vehicle_id}" not in response.text

    for actor, own in ((engineer, mine), (other_engineer, theirs)):
        other = theirs if own is mine else mine
        ids = listed(actor)
        assert own["id"] in ids and other["id"] not in ids
        assert usable(actor, own["id"]) and not usable(actor, other["id"])
        assert client.get(f"{BASE}/{own['id']}", headers=actor.headers).status_code == 200
        assert_problem(
            client.get(f"{BASE}/{other['id']}", headers=actor.headers),
            404,
            f"no vehicle {other['id']}",
        )
        # Naming the other owner does not reveal their private vehicles either.
        assert other["id"] not in listed(actor, owner_id=other["owner_id"])
    shared = listed(viewer)
    assert mine["id"] not in shared and theirs["id"] not in shared
    assert shared and shared <= listed(engineer)
    assert_problem(client.get(f"{BASE}/{mine['id']}", headers=viewer.headers), 404)
    # Admins manage every vehicle: any by id, another owner's list with owner_id; their
    # default list is, as for everyone, what they can submit with.
    assert client.get(f"{BASE}/{theirs['id']}", headers=admin.headers).status_code == 200
    assert listed(admin, owner_id=other_engineer.id) == {theirs["id"]}
    assert theirs["id"] not in listed(admin)
