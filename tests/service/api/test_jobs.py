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


def test_owner_reads_own_job_others_get_404(
    client: StrictClient,
    admin: Actor,
    engineer: Actor,
    other_engineer: Actor,
    viewer: Actor,
    engine: Engine,
    settings: Settings,
) -> None:
    campaign_id, job_id = _queued_campaign(engine, settings, engineer.id)
    with Session(engine) as session:  # a system job (no owner), as the reaper makes them
        system = Job(kind="aggregation", owner_id=None)
        session.add(system)
        session.commit()
        system_id = system.id

    mine = client.get(f"/api/v1/jobs/{job_id}", headers=engineer.headers)
    assert mine.status_code == 200
    body = mine.json()
    assert body["id"] == job_id and body["owner_id"] == engineer.id
    assert body["subject"] == {"collection": "campaigns", "id": campaign_id}
    assert body["campaign_id"] == campaign_id and body["status"] == "queued"
    # The subject is where the job's own resource lives.
    assert client.get(f"/api/v1/campaigns/{campaign_id}", headers=engineer.headers).is_success

    # Anyone else: the same 404 as for an id that does not exist, so ids reveal nothing.
    missing = assert_problem(
        client.get("/api/v1/jobs/999999999", headers=other_engineer.headers), 404
    )
    for actor in (other_engineer, viewer):
        other = assert_problem(client.get(f"/api/v1/jobs/{job_id}", headers=actor.headers), 404)
        assert other["detail"] == f"no job {job_id}"
        assert missing["detail"] == "no job 999999999"
        assert_problem(client.get(f"/api/v1/jobs/{system_id}", headers=engineer.headers), 404)
    assert_problem(client.get(f"/api/v1/jobs/{job_id}"), 401)

    # Admins read every job, with or without an owner.
    assert client.get(f"/api/v1/jobs/{job_id}", headers=admin.headers).json() == body
    sys_body = client.get(f"/api/v1/jobs/{system_id}", headers=admin.headers).json()
    assert sys_body["owner_id"] is None and sys_body["subject"] is None
    # The list stays admin-only, and shows the same subject.
    assert_problem(client.get("/api/v1/jobs", headers=engineer.headers), 403)
    listed = client.get(f"/api/v1/jobs?owner_id={engineer.id}", headers=admin.headers).json()
    assert [j["subject"] for j in listed["items"]] == [body["subject"]]


def test_job_views_import_no_domain() -> None:
    # The generic job views find a job's subject through the foreign keys to ``jobs``.
    import ast
    from pathlib import Path

    import roadload_service.jobs.views as views

    tree = ast.parse(Path(views.__file__).read_text(encoding="utf-8"))
    imported = {
        node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module
    } | {a.name for node in ast.walk(tree) if isinstance(node, ast.Import) for a in node.names}
    domains = ("campaigns", "estimations", "measurements", "datasets", "vehicles")
    assert not [m for m in imported if any(f"roadload_service.{d}" in m for d in domains)]
    assert {t.name for t in views.subject_tables()} >= {"campaigns", "estimations"}
