"""People by name in the API's answers: owners, authors and actors carry their user names.

The dashboard shows these names (never "user #3"); they come in the same answer as the ids
(a correlated subquery, `roadload_service.auth.models.username_of`), so no client looks users
up, and a reader without the admin role, who cannot list users, sees them too.
"""

from __future__ import annotations

from roadload import DEFAULT_VEHICLE

from .conftest import Actor, StrictClient
from .test_datasets import _dataset, _make_region
from .test_measurements import _upload

API = "/api/v1"


def test_vehicles_name_their_owner(client: StrictClient, engineer: Actor) -> None:
    body = {"name": "named van", **DEFAULT_VEHICLE.to_dict()}
    made = client.post(f"{API}/vehicles", json=body, headers=engineer.headers)
    assert made.status_code == 201, made.text
    assert made.json()["owner_name"] == engineer.user.username
    listing = client.get(f"{API}/vehicles", params={"limit": 500}, headers=engineer.headers)
    by_id = {v["id"]: v for v in listing.json()["items"]}
    assert by_id[made.json()["id"]]["owner_name"] == engineer.user.username
    # The seeded default is shared: it has no owner, so no name.
    assert all(v["owner_name"] is None for v in by_id.values() if v["shared"])


def test_measurements_name_their_uploader(
    client: StrictClient, engineer: Actor, viewer: Actor
) -> None:
    made = _upload(client, engineer)
    assert made.status_code == 201, made.text
    assert made.json()["owner_name"] == engineer.user.username
    got = client.get(f"{API}/measurements/{made.json()['id']}", headers=viewer.headers)
    assert got.json()["owner_name"] == engineer.user.username


def test_dataset_versions_name_their_author(
    client: StrictClient, admin: Actor, viewer: Actor
) -> None:
    region = _make_region(client, admin)
    url = f"{API}/regions/{region['id']}/versions"
    made = client.post(url, json={"reason": "named", "dataset": _dataset()}, headers=admin.headers)
    assert made.status_code == 201, made.text
    listing = client.get(url, headers=viewer.headers).json()["items"]
    assert [(v["number"], v["author_name"]) for v in listing] == [
        (2, admin.user.username),
        (1, admin.user.username),
    ]


def test_audit_entries_name_their_actor(client: StrictClient, admin: Actor) -> None:
    region = _make_region(client, admin)
    got = client.get(
        f"{API}/audit",
        params={"object_type": "region", "object_id": region["id"]},
        headers=admin.headers,
    ).json()["items"]
    assert [(e["actor_id"], e["actor_name"]) for e in got] == [(admin.id, admin.user.username)]
