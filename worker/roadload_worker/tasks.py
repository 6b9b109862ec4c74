"""The worker's tasks: ids in, call the service, done.

The logic (attempts, idempotence, storage, progress) lives in the kinds' flows
(`roadload_service.campaigns.flows`, `roadload_service.estimations.flows`,
`roadload_service.studies.flows`, `roadload_service.schedules.flows`) on the protocol of
`roadload_service.jobs`, and the numbers in `roadload`; a task only adapts Celery to them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from celery import current_task
from celery.exceptions import SoftTimeLimitExceeded

from roadload_service.campaigns import flows as campaigns
from roadload_service.estimations import flows as estimations
from roadload_service.jobs.queue import (
    TASK_AGGREGATE,
    TASK_CHUNK,
    TASK_ESTIMATION,
    TASK_REAP,
    TASK_SCHEDULE,
    TASK_STUDY_AGGREGATE,
    TASK_STUDY_CHUNK,
)
from roadload_service.schedules import flows as schedules
from roadload_service.settings import get_settings
from roadload_service.studies import flows as studies
from roadload_worker.app import celery_app, worker_settings
from roadload_worker.runtime import reap_now, sessions


def _delivery_id() -> str | None:
    """Return the Celery task id of the message being run (None outside a worker)."""
    request = getattr(current_task, "request", None)
    value = getattr(request, "id", None)
    return str(value) if value is not None else None


def _bounded(
    run: Callable[..., None],
    fail: Callable[[Any, int, str], None],
    job_id: int,
    *unit: int,
    what: str,
    hint: str = "",
) -> None:
    """Run one unit of a job; past the soft time limit, fail the job instead of retrying it.

    A unit too large for the limit would time out on every attempt, so the job fails at once
    with a message saying which unit and what to change (``hint``).
    """
    try:
        run(
            sessions(),
            get_settings(),
            job_id,
            *unit,
            stale_after_s=worker_settings.reaper_stale_s,
            delivery_id=_delivery_id(),
        )
    except SoftTimeLimitExceeded:
        limit = worker_settings.task_soft_time_limit_s
        fail(sessions(), job_id, f"{what} exceeded the time limit of {limit:g} s{hint}")


def _campaign_chunk(campaign_id: int, chunk_index: int) -> None:
    """Simulate and store one chunk of a campaign."""
    _bounded(
        campaigns.run_chunk,
        campaigns.fail_campaign,
        campaign_id,
        chunk_index,
        what=f"chunk {chunk_index}",
        hint="; use a smaller chunk size",
    )


def _campaign_aggregate(campaign_id: int) -> None:
    """Merge a campaign's chunks into its result."""
    _bounded(campaigns.aggregate, campaigns.fail_campaign, campaign_id, what="the aggregation")


def _estimation_run(estimation_id: int) -> None:
    """Estimate one measurement's road and store it."""
    _bounded(
        estimations.run_estimation,
        estimations.fail_estimation,
        estimation_id,
        what="the estimation",
    )


def _study_chunk(study_id: int, unit_index: int) -> None:
    """Simulate and store one chunk of one variant of a study."""
    _bounded(
        studies.run_chunk,
        studies.fail_study,
        study_id,
        unit_index,
        what=f"chunk unit {unit_index}",
        hint="; use a smaller chunk size",
    )


def _study_aggregate(study_id: int) -> None:
    """Build every variant's result and the study's study.json."""
    _bounded(studies.aggregate, studies.fail_study, study_id, what="the aggregation")


def _schedule_run(schedule_id: int) -> None:
    """Simulate a schedule's events and store its schedule.json."""
    _bounded(schedules.run_schedule, schedules.fail_schedule, schedule_id, what="the schedule")


def _jobs_reap() -> dict[str, Any]:
    """Reconcile the database with the broker once (also runs on a timer in every worker)."""
    return reap_now(worker_settings.reaper_stale_s)


# Registered by call, not by decorator: Celery ships no type information, and an untyped
# decorator would erase the bodies' signatures for the type checker.
campaign_chunk = celery_app.task(name=TASK_CHUNK)(_campaign_chunk)
campaign_aggregate = celery_app.task(name=TASK_AGGREGATE)(_campaign_aggregate)
jobs_reap = celery_app.task(name=TASK_REAP)(_jobs_reap)
estimation_run = celery_app.task(name=TASK_ESTIMATION)(_estimation_run)
study_chunk = celery_app.task(name=TASK_STUDY_CHUNK)(_study_chunk)
study_aggregate = celery_app.task(name=TASK_STUDY_AGGREGATE)(_study_aggregate)
schedule_run = celery_app.task(name=TASK_SCHEDULE)(_schedule_run)
