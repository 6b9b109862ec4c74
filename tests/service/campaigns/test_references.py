"""Deleting one's own campaign never takes another user's comparison with it (issue 10)."""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

from tests.service.api.conftest import Actor, StrictClient, assert_problem
from tests.service.campaigns.test_campaigns import API, run_campaign


def _compare(client: StrictClient, actor: Actor, ids: list[int], reference: int) -> dict[str, Any]:
    response = client.post(
        f"{API}/comparisons",
        json={"campaign_ids": ids, "reference_campaign_id": reference},
        headers=actor.headers,
    )
    assert response.status_code == 201, response.text
    body: dict[str, Any] = response.json()
    return body


def test_a_campaign_in_another_users_comparison_is_not_deleted(
    client: StrictClient,
    engineer: Actor,
    other_engineer: Actor,
    admin: Actor,
    run_inline: Callable[[int], None],
) -> None:
    mine = run_campaign(client, engineer, run_inline, name="mine")
    theirs = run_campaign(client, other_engineer, run_inline, region="B", name="theirs")
    # The other user compares against my campaign, and with it against their own.
    as_reference = _compare(client, other_engineer, [mine["id"], theirs["id"]], mine["id"])
    as_member = _compare(client, other_engineer, [theirs["id"], mine["id"]], theirs["id"])
    own = _compare(client, engineer, [mine["id"]], mine["id"])
    url = f"{API}/campaigns/{mine['id']}"

    for actor in (engineer, admin):
        refused = client.delete(url, headers=actor.headers)
        assert_problem(refused, 409, "used by another user's comparisons")
        detail = refused.json()["detail"]
        assert f"{as_reference['id']} (user {other_engineer.id})" in detail
        assert f"{as_member['id']} (user {other_engineer.id})" in detail
        # Word-bounded: an id may be a substring of another (4 in "campaign 34").
        assert not re.search(rf"\b{own['id']} ", detail)
    # Nothing went: the campaign, and the other user's comparisons exactly as they were.
    assert client.get(url, headers=engineer.headers).status_code == 200
    for comparison in (as_reference, as_member, own):
        got = client.get(f"{API}/comparisons/{comparison['id']}", headers=other_engineer.headers)
        assert got.status_code == 200 and got.json() == comparison
    plot = f"{API}/comparisons/{as_reference['id']}/plots/quantile"
    assert client.get(plot, headers=other_engineer.headers).status_code == 200

    # Once the other user no longer uses it, the owner deletes it; their own comparison with
    # it as reference goes with it, as before.
    for comparison in (as_reference, as_member):
        gone = f"{API}/comparisons/{comparison['id']}"
        assert client.delete(gone, headers=other_engineer.headers).status_code == 204
    assert client.delete(url, headers=engineer.headers).status_code == 204
    assert_problem(client.get(f"{API}/comparisons/{own['id']}", headers=engineer.headers), 404)
    kept = client.get(f"{API}/campaigns/{theirs['id']}", headers=engineer.headers)
    assert kept.status_code == 200
