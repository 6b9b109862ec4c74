from __future__ import annotations

from sqlalchemy import Engine
from sqlalchemy.orm import Session

from roadload_service.campaigns import service
from roadload_service.jobs.models import Job
from roadload_service.settings import Settings

from .conftest import Actor, StrictClient, assert_problem

SMALL = {"simulations_per_situation": 2, "profile_length_km": 0.2, "virtual_customers": 10}


def _queued_campaign(engine: Engine, settings: Settings, owner_id: int) -> tuple[int, int]:
    with Session(engine, expire_on_commit=False) as session:
        campaign = service.create_campaign(
            session,
            settings,
            owner_id=owner_id,
            region="A",
            seed=1,
            settings_overrides=SMALL,
            enqueue=False,  # nothing sent: the test needs only the rows
        )
        assert campaign.job_id is not None
        return campaign.id, campaign.job_id


def test_admin_lists_jobs_with_their_campaign_and_filters(
    client: StrictClient, admin: Actor, engineer: Actor, engine: Engine, settings: Settings
) -> None:
    mine = [_queued_campaign(engine, settings, engineer.id) for _ in range(2)]
    other = _queued_campaign(engine, settings, admin.id)
    with Session(engine) as session:  # one of the engineer's jobs has failed
        failed = session.get(Job, mine[1][1])
        assert failed is not None
        failed.status, failed.error = "failed", "chunk 0: out of patience"
        session.commit()

    body = client.get(f"/api/v1/jobs?owner_id={engineer.id}", headers=admin.headers).json()
    assert body["total"] == 2 and body["limit"] == 50 and body["offset"] == 0
    # Newest first, each with the campaign it runs.
    assert [(j["campaign_id"], j["id"]) for j in body["items"]] == list(reversed(mine))
    assert {j["owner_id"] for j in body["items"]} == {engineer.id}

    failed_only = client.get(
        f"/api/v1/jobs?owner_id={engineer.id}&status=failed", headers=admin.headers
    ).json()
    assert [j["id"] for j in failed_only["items"]] == [mine[1][1]]
    assert failed_only["items"][0]["error"] == "chunk 0: out of patience"
    either = client.get(
        f"/api/v1/jobs?owner_id={engineer.id}&status=failed&status=queued", headers=admin.headers
    ).json()
    assert either["total"] == 2

    one = client.get(f"/api/v1/jobs/{other[1]}", headers=admin.headers).json()
    assert one["campaign_id"] == other[0] and one["kind"] == "campaign"
    assert one["status"] == "queued" and one["attempts"] == 0

    assert_problem(client.get("/api/v1/jobs/999999999", headers=admin.headers), 404, "no job")
    assert_problem(client.get("/api/v1/jobs?status=asleep", headers=admin.headers), 422)
    assert_problem(client.get("/api/v1/jobs", headers=engineer.headers), 403)
