"""Guards on evidence (issue 15 §6): weak evidence is stored only when confirmed.

Accepting an estimation that found no θ modulation, or building a version that keeps values
from the previous one (a road type below ``evidence_min_drives_for_std`` drives), answers 409
without ``confirm: true``, with a detail that says what would be stored, and stores nothing;
with ``confirm: true`` it proceeds. A version the dataset checks refuse is an "Invalid
dataset", its detail naming the region once.
"""

from __future__ import annotations

from functools import cache
from typing import Any

from sqlalchemy import Engine, update

from roadload_service.estimations.models import Estimation
from tests.service.api.conftest import Actor, StrictClient, assert_problem

from .conftest import ESTIMATIONS, upload
from .synthetic import CHANNEL_MAP, Recording, recording


@cache
def _recording() -> Recording:
    return recording(41, speed_kmh=45.0)


def _estimated(client: StrictClient, engineer: Actor, run: Any, region: dict[str, Any]) -> int:
    meta = {"channel_map": CHANNEL_MAP, "road_type": "city", "region": region["name"]}
    made = upload(client, engineer, _recording().content, metadata=meta)
    assert made.status_code == 201, made.text
    response = client.post(
        ESTIMATIONS, json={"measurement_id": made.json()["id"]}, headers=engineer.headers
    )
    assert response.status_code == 202, response.text
    estimation_id = int(response.json()["id"])
    run(estimation_id)
    return estimation_id


def _versions(client: StrictClient, actor: Actor, region: dict[str, Any]) -> list[int]:
    listing = client.get(f"/api/v1/regions/{region['id']}/versions", headers=actor.headers)
    assert listing.status_code == 200, listing.text
    body = listing.json()
    items = body["items"] if isinstance(body, dict) else body
    return sorted(int(v["number"]) for v in items)


def test_accepting_without_theta_modulation_needs_confirmation(
    client: StrictClient, engineer: Actor, engine: Engine, run: Any, region: dict[str, Any]
) -> None:
    estimation_id = _estimated(client, engineer, run, region)
    # What the worker stores for a road without section-variance modulation (θ = ∞): null.
    with engine.begin() as conn:
        conn.execute(update(Estimation).where(Estimation.id == estimation_id).values(theta=None))
    accept = f"{ESTIMATIONS}/{estimation_id}/accept"
    refused = assert_problem(
        client.post(accept, headers=engineer.headers), 409, "found no θ modulation (no θ)"
    )
    assert refused["title"] == "Confirmation needed" and refused["confirm_required"] is True
    assert f"a city drive of region {region['name']!r}" in refused["detail"]
    assert "whose θ does not" in refused["detail"]
    # Nothing was stored by the refused request.
    shown = client.get(f"{ESTIMATIONS}/{estimation_id}", headers=engineer.headers).json()
    assert shown["accepted"] is False
    # confirm: false is the same as no body; confirm: true proceeds.
    assert_problem(client.post(accept, json={"confirm": False}, headers=engineer.headers), 409)
    done = client.post(accept, json={"confirm": True}, headers=engineer.headers)
    assert done.status_code == 200, done.text
    assert done.json()["accepted"] is True


def test_a_finite_theta_is_accepted_without_confirmation(
    client: StrictClient, engineer: Actor, run: Any, region: dict[str, Any]
) -> None:
    estimation_id = _estimated(client, engineer, run, region)
    done = client.post(f"{ESTIMATIONS}/{estimation_id}/accept", headers=engineer.headers)
    assert done.status_code == 200, done.text


def test_a_version_below_the_minimum_needs_confirmation_and_says_what_it_stores(
    client: StrictClient, engineer: Actor, admin: Actor, run: Any, region: dict[str, Any]
) -> None:
    estimation_id = _estimated(client, engineer, run, region)
    accepted = client.post(f"{ESTIMATIONS}/{estimation_id}/accept", headers=engineer.headers)
    assert accepted.status_code == 200, accepted.text
    build = f"/api/v1/regions/{region['id']}/versions/from-estimations"
    refused = assert_problem(
        client.post(build, json={"reason": "one drive"}, headers=admin.headers),
        409,
        "S0 std, θ std, speed std kept from version 1 for city: 1 drive, fewer than 5",
    )
    assert refused["detail"].startswith(f"region {region['name']!r}: the new version would store")
    assert refused["would_store"] == refused["detail"]
    assert _versions(client, admin, region) == [1]
    made = client.post(build, json={"reason": "one drive", "confirm": True}, headers=admin.headers)
    assert made.status_code == 201, made.text
    assert made.json()["number"] == 2
    assert _versions(client, admin, region) == [1, 2]


def test_a_version_the_dataset_checks_refuse_is_an_invalid_dataset(
    client: StrictClient,
    engineer: Actor,
    admin: Actor,
    engine: Engine,
    run: Any,
    region: dict[str, Any],
) -> None:
    estimation_id = _estimated(client, engineer, run, region)
    assert client.post(f"{ESTIMATIONS}/{estimation_id}/accept", headers=engineer.headers).is_success
    # An S0 mean of 1 m³ is far above the ISO 8608 classes' span: the dataset sanity check
    # refuses it, and the build must say so under its own title.
    with engine.begin() as conn:
        conn.execute(update(Estimation).where(Estimation.id == estimation_id).values(s0_m3=1.0))
    build = f"/api/v1/regions/{region['id']}/versions/from-estimations"
    refused = assert_problem(
        client.post(build, json={"reason": "bad", "confirm": True}, headers=admin.headers), 422
    )
    assert refused["title"] == "Invalid dataset"
    assert refused["detail"].count(region["name"]) == 1, refused["detail"]
    assert _versions(client, admin, region) == [1]
