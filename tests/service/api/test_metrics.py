"""``GET /metrics`` on the real app and database: who may read it, and the job gauges' values.

The gauges are read from the job tables at scrape time, so a campaign whose rows are in a known
state (created without sending, one chunk started, then finished) must show exactly that. The
workers' counters in a real prefork worker are checked in ``tests/e2e/test_ops_over_http.py``.
"""

from __future__ import annotations

from collections.abc import Iterator
from datetime import timedelta

import pytest
from fastapi import FastAPI
from prometheus_client.parser import text_string_to_metric_families
from pydantic import SecretStr
from sqlalchemy import Engine, update
from sqlalchemy.orm import Session

from roadload_service import metrics
from roadload_service.app import create_app
from roadload_service.campaigns import service
from roadload_service.campaigns.models import CampaignTask
from roadload_service.db import utcnow
from roadload_service.jobs.models import Job
from roadload_service.settings import Settings

from .conftest import Actor, StrictClient, assert_problem

TOKEN = "scrape-token-" + "x" * 32
SMALL = {"simulations_per_situation": 2, "profile_length_km": 0.2, "virtual_customers": 10}
Samples = dict[tuple[str, tuple[tuple[str, str], ...]], float]


@pytest.fixture
def scraper(app: FastAPI, settings: Settings, engine: Engine) -> Iterator[StrictClient]:
    """A client of an app whose settings configure the scrape token."""
    configured = settings.model_copy(update={"metrics_token": SecretStr(TOKEN)})
    with StrictClient(create_app(configured, engine=engine)) as client:
        yield client


def scrape(client: StrictClient) -> Samples:
    response = client.get("/metrics", headers={"Authorization": f"Bearer {TOKEN}"})
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("text/plain")
    return {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for family in text_string_to_metric_families(response.text)
        for s in family.samples
    }


def value(samples: Samples, name: str, **labels: str) -> float:
    return samples.get((name, tuple(sorted(labels.items()))), 0.0)


def test_only_admins_and_the_token_read_metrics(
    scraper: StrictClient, client: StrictClient, admin: Actor, engineer: Actor
) -> None:
    assert_problem(scraper.get("/metrics"), 401)
    assert_problem(scraper.get("/metrics", headers={"Authorization": "Bearer wrong"}), 401)
    assert_problem(scraper.get("/metrics", headers=engineer.headers), 403, "admins")
    assert scraper.get("/metrics", headers=admin.headers).status_code == 200
    assert "roadload_queued_units" in scraper.get("/metrics", headers=admin.headers).text
    # Without a configured token no bearer value is a scrape token.
    assert_problem(client.get("/metrics", headers={"Authorization": f"Bearer {TOKEN}"}), 401)
    assert client.get("/metrics", headers=admin.headers).status_code == 200


def test_gauges_follow_a_campaign_queued_running_and_finished(
    scraper: StrictClient, engine: Engine, settings: Settings, engineer: Actor
) -> None:
    before = scrape(scraper)
    with Session(engine, expire_on_commit=False) as session:
        campaign = service.create_campaign(
            session,
            settings,
            owner_id=engineer.id,
            region="A",
            seed=1,
            settings_overrides=SMALL,
            chunk_size=1,
            enqueue=False,  # rows only: nothing is sent, no worker runs
        )
    assert campaign.chunk_count >= 2 and campaign.job_id is not None
    job_id = campaign.job_id

    queued = scrape(scraper)
    for name, delta in (("roadload_queued_units", campaign.chunk_count),):
        got = value(queued, name, kind="campaign", unit="chunk")
        assert got - value(before, name, kind="campaign", unit="chunk") == delta
    # The aggregation waits for the chunks, not for a worker: not queued yet.
    for name in ("roadload_queued_units", "roadload_running_units"):
        got = value(queued, name, kind="campaign", unit="aggregate")
        assert got == value(before, name, kind="campaign", unit="aggregate")
    active = ("roadload_active_jobs", {"kind": "campaign", "status": "queued"})
    assert value(queued, active[0], **active[1]) - value(before, active[0], **active[1]) == 1

    # One chunk sent and started (an attempt after its send): one unit running, one less queued.
    now = utcnow()
    with Session(engine) as session:
        session.execute(
            update(CampaignTask)
            .where(
                CampaignTask.campaign_id == campaign.id,
                CampaignTask.kind == "chunk",
                CampaignTask.chunk_index == 0,
            )
            .values(sent_at=now - timedelta(seconds=1), started_at=now, heartbeat_at=now)
        )
        session.execute(update(Job).where(Job.id == job_id).values(status="running"))
        session.commit()
    running = scrape(scraper)
    chunk = {"kind": "campaign", "unit": "chunk"}
    assert (
        value(running, "roadload_running_units", **chunk)
        - value(before, "roadload_running_units", **chunk)
        == 1
    )
    assert (
        value(running, "roadload_queued_units", **chunk)
        - value(before, "roadload_queued_units", **chunk)
        == campaign.chunk_count - 1
    )

    # Finished 42 s after submission: out of the gauges, into the duration histogram.
    with Session(engine) as session:
        job = session.get(Job, job_id)
        assert job is not None
        job.status, job.finished_at = "succeeded", job.created_at + timedelta(seconds=42)
        session.commit()
    done = scrape(scraper)
    for name in ("roadload_queued_units", "roadload_running_units"):
        assert value(done, name, **chunk) == value(before, name, **chunk)
    finished = {"kind": "campaign", "status": "succeeded"}
    hist = "roadload_job_duration_seconds"

    def grew(name: str, **labels: str) -> float:
        return value(done, name, **labels) - value(before, name, **labels)

    assert grew(f"{hist}_count", **finished) == 1
    assert grew(f"{hist}_sum", **finished) == pytest.approx(42.0, abs=1e-3)
    assert grew(f"{hist}_bucket", le="60.0", **finished) == 1
    assert grew(f"{hist}_bucket", le="30.0", **finished) == 0
    assert grew(f"{hist}_bucket", le="+Inf", **finished) == 1


def test_worker_instruments_appear_on_the_scrape(scraper: StrictClient) -> None:
    # This process is not in multiprocess mode and has no metrics directory: its own
    # registry is served, so what the job code records here is on the scrape.
    before = scrape(scraper)
    metrics.attempt("campaign", "chunk")
    metrics.resend("campaign", "chunk", "lost")
    metrics.resend("estimation", "run", "dead")
    metrics.unit_duration("campaign", "aggregate", 3.0)
    with pytest.raises(RuntimeError), metrics.timed_unit("estimation", "run"):
        raise RuntimeError("the filter diverged")
    after = scrape(scraper)

    def grew(name: str, **labels: str) -> float:
        return value(after, name, **labels) - value(before, name, **labels)

    assert grew("roadload_attempts_total", kind="campaign", unit="chunk") == 1
    assert grew("roadload_reaper_resends_total", kind="campaign", unit="chunk", reason="lost") == 1
    assert grew("roadload_reaper_resends_total", kind="estimation", unit="run", reason="dead") == 1
    aggregate = {"kind": "campaign", "unit": "aggregate", "outcome": "succeeded"}
    assert grew("roadload_unit_duration_seconds_count", **aggregate) == 1
    assert grew("roadload_unit_duration_seconds_sum", **aggregate) == pytest.approx(3.0)
    failed = {"kind": "estimation", "unit": "run", "outcome": "failed"}
    assert grew("roadload_unit_duration_seconds_count", **failed) == 1
    with pytest.raises(ValueError, match="reason"):
        metrics.resend("campaign", "chunk", "bored")
