"""Studies in the audit log (create, cancel, delete), and studies naming their owner."""

from __future__ import annotations

from tests.service.api.conftest import Actor, StrictClient, assert_problem
from tests.service.studies.test_studies import API, STUDIES, create


def test_cancel_and_delete_are_audited(client: StrictClient, engineer: Actor, admin: Actor) -> None:
    study = create(client, engineer)
    assert study["owner_name"] == engineer.user.username
    url = f"{STUDIES}/{study['id']}"
    # Queued: a delete is refused (409), and writes no entry.
    assert_problem(client.delete(url, headers=engineer.headers), 409)
    assert client.post(f"{url}/cancel", headers=engineer.headers).status_code == 200
    assert client.get(url, headers=engineer.headers).json()["status"] == "cancelled"
    assert client.delete(url, headers=admin.headers).status_code == 204
    entries = client.get(
        f"{API}/audit",
        params={"object_type": "study", "object_id": study["id"]},
        headers=admin.headers,
    ).json()["items"]
    assert [(e["action"], e["actor_name"]) for e in entries] == [
        ("study.delete", admin.user.username),
        ("study.cancel", engineer.user.username),
        ("study.create", engineer.user.username),
    ]
