"""The reaper gives the chunk that completes a campaign its grace to send the aggregation."""

from __future__ import annotations

from datetime import timedelta

from fastapi import FastAPI
from sqlalchemy import select, update

from roadload_service.campaigns import flows, scheduled
from roadload_service.campaigns.models import Campaign, CampaignTask, CampaignTaskKind
from roadload_service.jobs.liveness import Action, decide
from roadload_service.jobs.models import Job
from roadload_service.jobs.units import state_of
from roadload_service.settings import Settings
from tests.service.api.conftest import Actor, StrictClient
from tests.service.campaigns.test_campaigns import create

STALE_S = 3.0


def test_an_aggregation_ready_just_now_waits_out_the_grace_from_its_last_chunk(
    client: StrictClient, app: FastAPI, settings: Settings, engineer: Actor
) -> None:
    factory = app.state.sessionmaker
    campaign = create(client, engineer)  # two chunks
    for index in range(2):
        flows.run_chunk(factory, settings, campaign["id"], index)
    with factory() as session:
        # As if the last chunk's process died before it claimed the aggregation.
        session.execute(
            update(CampaignTask)
            .where(
                CampaignTask.campaign_id == campaign["id"],
                CampaignTask.kind == CampaignTaskKind.AGGREGATE.value,
            )
            .values(sent_at=None, celery_task_id=None)
        )
        session.commit()
        job_id = session.scalar(select(Campaign.job_id).where(Campaign.id == campaign["id"]))
        job = session.get(Job, job_id)
        assert job is not None
        [item] = scheduled.pending(session, job)
        assert item.label == "aggregate" and item.ready_at is not None
        # The job is older than the grace; the aggregation became ready when its last chunk
        # was stored, a moment ago.
        old_job = job.created_at - timedelta(hours=1)
        job.created_at = old_job
        state = state_of(item.unit, job, item.ready_at)
        assert state.created_at == item.ready_at
        ready = item.ready_at

        def action(after_s: float) -> Action:
            return decide(
                state,
                now=ready + timedelta(seconds=after_s),
                in_broker=None,
                max_attempts=3,
                stale_after_s=STALE_S,
            )

        assert action(0.5) is Action.WAIT  # the completing chunk is sending it
        assert action(STALE_S + 0.5) is Action.SEND  # it did not: the reaper does
        # Judged from the job's creation, it would have been sent at once.
        assert (
            decide(
                state_of(item.unit, job),
                now=ready + timedelta(seconds=0.5),
                in_broker=None,
                max_attempts=3,
                stale_after_s=STALE_S,
            )
            is Action.SEND
        )
        session.rollback()
