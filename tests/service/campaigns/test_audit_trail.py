"""Campaigns and comparisons in the audit log, and campaigns naming their owner.

Creating, cancelling and deleting a campaign and creating a comparison each write one entry
by the acting user; a refused cancel or delete (409) writes none, as its entry is added in
the change's own transaction.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from tests.service.api.conftest import Actor, StrictClient, assert_problem
from tests.service.campaigns.test_campaigns import API, create, run_campaign


def _entries(client: StrictClient, admin: Actor, kind: str, object_id: int) -> list[dict[str, Any]]:
    got = client.get(
        f"{API}/audit",
        params={"object_type": kind, "object_id": object_id},
        headers=admin.headers,
    )
    assert got.status_code == 200, got.text
    items: list[dict[str, Any]] = got.json()["items"]
    return items


def test_create_and_cancel_are_audited(client: StrictClient, engineer: Actor, admin: Actor) -> None:
    campaign = create(client, engineer)
    assert campaign["owner_name"] == engineer.user.username
    listed = client.get(f"{API}/campaigns", params={"owner": engineer.id}, headers=admin.headers)
    assert [c["owner_name"] for c in listed.json()["items"]] == [engineer.user.username]
    url = f"{API}/campaigns/{campaign['id']}"
    # An admin cancels the engineer's campaign: the entry names the admin.
    assert client.post(f"{url}/cancel", headers=admin.headers).status_code == 200
    assert_problem(client.post(f"{url}/cancel", headers=engineer.headers), 409)
    entries = _entries(client, admin, "campaign", campaign["id"])
    assert [(e["action"], e["actor_name"]) for e in entries] == [
        ("campaign.cancel", admin.user.username),
        ("campaign.create", engineer.user.username),
    ]
    assert entries[1]["detail"] == {
        "dataset_version_id": campaign["dataset_version_id"],
        "parent_id": None,
        "simulations_per_situation": 4,
    }


def test_delete_is_audited_and_a_refused_one_is_not(
    client: StrictClient, engineer: Actor, admin: Actor, run_inline: Callable[[int], None]
) -> None:
    queued = create(client, engineer)
    # Still queued: the delete is refused, and so is its entry.
    assert_problem(client.delete(f"{API}/campaigns/{queued['id']}", headers=engineer.headers), 409)
    assert [e["action"] for e in _entries(client, admin, "campaign", queued["id"])] == [
        "campaign.create"
    ]
    done = run_campaign(client, engineer, run_inline)
    deleted = client.delete(f"{API}/campaigns/{done['id']}", headers=engineer.headers)
    assert deleted.status_code == 204, deleted.text
    entries = _entries(client, admin, "campaign", done["id"])
    assert [(e["action"], e["actor_id"]) for e in entries] == [
        ("campaign.delete", engineer.id),
        ("campaign.create", engineer.id),
    ]


def test_comparison_create_is_audited(
    client: StrictClient, engineer: Actor, admin: Actor, run_inline: Callable[[int], None]
) -> None:
    first = run_campaign(client, engineer, run_inline)
    second = run_campaign(client, engineer, run_inline, seed=8)
    body = {
        "campaign_ids": [first["id"], second["id"]],
        "reference_campaign_id": first["id"],
        "design_quantile": 0.99,
        "criterion": "sprung_acceleration",
    }
    made = client.post(f"{API}/comparisons", json=body, headers=engineer.headers)
    assert made.status_code in (200, 201), made.text
    entries = _entries(client, admin, "comparison", made.json()["id"])
    assert [(e["action"], e["actor_id"]) for e in entries] == [("comparison.create", engineer.id)]
    assert entries[0]["detail"] == {
        "campaign_ids": [first["id"], second["id"]],
        "reference_campaign_id": first["id"],
        "criterion": "sprung_acceleration",
    }
