"""The reaper's per-unit liveness under load: another campaign keeps the workers busy.

The defects the one job protocol fixed, each under real workers on both setups:

* a unit whose message the broker lost is sent again within the stale interval, however busy
  the workers are (before: only once no task anywhere had beaten for the interval);
* units waiting their turn behind a busy worker are never sent again (their deliveries stay
  bounded): their messages are seen in the broker;
* an input that fails every time counts every attempt, records its error and fails the
  campaign at its attempt limit (before: the failure rolled the count back, forever).
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from sqlalchemy import select

from roadload import reference_document
from roadload_service.campaigns import service
from roadload_service.campaigns.models import Campaign, CampaignTask
from roadload_service.campaigns.status import campaign_status
from roadload_service.datasets.models import DatasetVersion
from roadload_service.datasets.service import create_dataset_version, create_region
from roadload_service.jobs.broker import waiting_task_ids
from roadload_service.jobs.models import Job
from roadload_service.settings import Settings
from tests.hardening.figures import record
from tests.worker.brokers import delete_messages
from tests.worker.conftest import Setup, Worker

pytestmark = pytest.mark.slow

STALE_S = 3.0
INTERVAL_S = 0.5
REAPER = {"ROADLOAD_REAPER_INTERVAL_S": str(INTERVAL_S), "ROADLOAD_REAPER_STALE_S": str(STALE_S)}
# The load: two chunks of 60 customers, 15 profiles of 45 km each: about 25 s a chunk at about
# 0.55 ms of a core per simulated km, well beyond the 9 s (three stale intervals) the tests
# need the workers busy. (At 20 customers a chunk the faster kernels finished it in 8 s.)
BUSY: dict[str, Any] = {
    "simulations_per_situation": 120,
    "profile_length_km": 45.0,
    "virtual_customers": 200,
    "bootstrap_replicates": 50,
}
SMALL: dict[str, Any] = {
    "simulations_per_situation": 1,
    "profile_length_km": 0.4,
    "virtual_customers": 100,
    "bootstrap_replicates": 50,
}
TERMINAL = ("succeeded", "failed", "cancelled")


def create(setup: Setup, settings: Settings, overrides: dict[str, Any], **kw: Any) -> Campaign:
    kw.setdefault("region", "A")
    with setup.sessions() as session:
        return service.create_campaign(
            session,
            settings,
            owner_id=setup.owner_id,
            seed=7,
            settings_overrides=overrides,
            **kw,
        )


def tasks(setup: Setup, campaign_id: int) -> dict[int, CampaignTask]:
    with setup.sessions() as session:
        rows = session.scalars(
            select(CampaignTask).where(
                CampaignTask.campaign_id == campaign_id, CampaignTask.kind == "chunk"
            )
        ).all()
        session.expunge_all()
        return {t.chunk_index: t for t in rows}


def status(setup: Setup, campaign_id: int) -> dict[str, Any]:
    with setup.sessions() as session:
        st: dict[str, Any] = campaign_status(session, campaign_id)
        return st


def wait_for(
    setup: Setup, campaign_id: int, done: Callable[[dict[str, Any]], bool], timeout_s: float
) -> dict[str, Any]:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        st = status(setup, campaign_id)
        if done(st):
            return st
        time.sleep(0.05)
    raise AssertionError(f"campaign {campaign_id} stuck at {status(setup, campaign_id)}")


def cancel(setup: Setup, settings: Settings, campaign_id: int) -> None:
    with setup.sessions() as session:
        try:
            service.cancel_campaign(session, settings, campaign_id)
        except service.CampaignStateError:
            pass  # finished already


@pytest.fixture
def busy(
    setup: Setup, start_worker: Callable[..., Worker]
) -> Iterator[tuple[Settings, Worker, Campaign]]:
    """A worker (two pool processes, the reaper every 0.5 s) kept busy by a long campaign."""
    settings = setup.with_broker(f"load-{uuid.uuid4().hex[:6]}")
    worker = start_worker(settings, concurrency=2, **REAPER)
    load = create(setup, settings, BUSY, chunk_size=60)  # two chunks: both processes busy
    wait_for(setup, load.id, lambda s: s["status"] == "running", timeout_s=30)
    yield settings, worker, load
    cancel(setup, settings, load.id)


def test_a_deleted_message_is_resent_within_the_stale_interval_under_load(
    setup: Setup, busy: tuple[Settings, Worker, Campaign]
) -> None:
    settings, worker, load = busy
    campaign = create(setup, settings, SMALL, chunk_size=1)
    lost = tasks(setup, campaign.id)[0].celery_task_id
    assert lost is not None and lost in (waiting_task_ids(settings) or set())
    assert delete_messages(settings, {lost}) == 1  # the broker lost it
    deleted_at = time.monotonic()
    while tasks(setup, campaign.id)[0].celery_task_id == lost:
        assert time.monotonic() - deleted_at < 4 * STALE_S, worker.text()[-3000:]
        time.sleep(0.05)
    resent_s = time.monotonic() - deleted_at
    assert status(setup, load.id)["status"] == "running"  # the workers were busy all along
    assert resent_s <= STALE_S, resent_s  # within the stale interval, the workers busy
    st = wait_for(setup, campaign.id, lambda s: s["status"] in TERMINAL, timeout_s=120)
    assert st["status"] == "succeeded", st
    assert tasks(setup, campaign.id)[0].attempts == 1  # sent twice, run once
    record(
        "lost message resent under load",
        round(resent_s, 2),
        unit="s",
        context=setup.name,
        combine="max",
    )
    print(f"\n[{setup.name}] deleted message resent {resent_s:.2f} s later (stale {STALE_S} s)")


def test_units_waiting_behind_a_busy_worker_are_not_resent(
    setup: Setup, busy: tuple[Settings, Worker, Campaign]
) -> None:
    settings, _, load = busy
    queued = create(setup, settings, {**SMALL, "simulations_per_situation": 50}, chunk_size=1)
    try:
        sent = {i: t.celery_task_id for i, t in tasks(setup, queued.id).items()}
        assert len(sent) == 50
        # Three stale intervals (six reaper runs each) behind the busy worker.
        time.sleep(3 * STALE_S)
        assert status(setup, load.id)["status"] == "running"
        now = tasks(setup, queued.id)
        assert {i: t.celery_task_id for i, t in now.items()} == sent  # none sent again
        assert all(t.attempts == 0 for t in now.values())
        waiting = waiting_task_ids(settings) or set()
        assert {i for i in sent.values() if i is not None} <= waiting  # one message each
    finally:
        cancel(setup, settings, queued.id)
    print(f"\n[{setup.name}] 50 queued units, {3 * STALE_S:g} s behind a busy worker: none resent")


def _broken_region(setup: Setup) -> str:
    """A region whose one version has survey rows, then its survey file deleted."""
    name = f"broken-{uuid.uuid4().hex[:8]}"
    doc = reference_document()["regions"]["A"]
    doc.pop("virtual_customers", None)
    doc["survey_rows"] = np.full((20, 15), 100.0 / 15).tolist()
    doc["surveyed_customers"] = 20
    with setup.sessions() as session:
        create_region(session, name)
        create_dataset_version(
            session,
            name,
            doc,
            author_id=setup.owner_id,
            reason="test",
            data_dir=setup.settings.data_dir,
        )
        session.commit()
    return name


def test_an_input_that_fails_every_time_fails_the_campaign_at_the_attempt_limit(
    setup: Setup, busy: tuple[Settings, Worker, Campaign]
) -> None:
    settings, _, _ = busy
    region = _broken_region(setup)
    # Queued behind the load's chunks; its attempts run once a pool process is free.
    campaign = create(setup, settings, SMALL, chunk_size=1, region=region)
    with setup.sessions() as session:
        version = session.get(DatasetVersion, campaign.dataset_version_id)
        assert version is not None and version.survey_path is not None
        (setup.settings.data_dir / version.survey_path).unlink()  # every read fails from now
    st = wait_for(setup, campaign.id, lambda s: s["status"] in TERMINAL, timeout_s=120)
    assert st["status"] == "failed", st
    assert "its inputs cannot be read" in st["error"] and "attempt 3 of 3" in st["error"], st
    unit = tasks(setup, campaign.id)[0]
    with setup.sessions() as session:
        job = session.get(Job, campaign.job_id)
        assert job is not None
        assert unit.attempts == 3 and job.attempts == 3  # every attempt counted
    print(f"\n[{setup.name}] failing input: {st['status']} after {unit.attempts} attempts")
