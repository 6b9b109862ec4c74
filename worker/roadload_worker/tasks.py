"""The worker's tasks: ids in, call the service, done.

The logic (attempts, idempotence, storage, progress) lives in the kinds' flows
(`roadload_service.campaigns.flows`, `roadload_service.estimations.flows`,
`roadload_service.studies.flows`) on the protocol of
`roadload_service.jobs`, and the numbers in `roadload`; a task only adapts Celery to them.
"""

from __future__ import annotations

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
    TASK_STUDY_AGGREGATE,
    TASK_STUDY_CHUNK,
)
from roadload_service.settings import get_settings
from roadload_service.studies import flows as studies
from roadload_worker.app import celery_app, worker_settings
from roadload_worker.runtime import reap_now, sessions


def _delivery_id() -> str | None:
    """Return the Celery task id of the message being run (None outside a worker)."""
    request = getattr(current_task, "request", None)
    value = getattr(request, "id", None)
    return str(value) if value is not None else None


def _campaign_chunk(campaign_id: int, chunk_index: int) -> None:
    """Simulate and store one chunk of a campaign."""
    try:
        campaigns.run_chunk(
            sessions(),
            get_settings(),
            campaign_id,
            chunk_index,
            stale_after_s=worker_settings.reaper_stale_s,
            delivery_id=_delivery_id(),
        )
    except SoftTimeLimitExceeded:
        # A chunk too large for the limit would time out on every attempt: fail it now.
        campaigns.fail_campaign(
            sessions(),
            campaign_id,
            f"chunk {chunk_index} exceeded the time limit of "
            f"{worker_settings.task_soft_time_limit_s:g} s; use a smaller chunk size",
        )


def _campaign_aggregate(campaign_id: int) -> None:
    """Merge a campaign's chunks into its result."""
    try:
        campaigns.aggregate(
            sessions(),
            get_settings(),
            campaign_id,
            stale_after_s=worker_settings.reaper_stale_s,
            delivery_id=_delivery_id(),
        )
    except SoftTimeLimitExceeded:
        campaigns.fail_campaign(
            sessions(),
            campaign_id,
            f"the aggregation exceeded the time limit of "
            f"{worker_settings.task_soft_time_limit_s:g} s",
        )


def _estimation_run(estimation_id: int) -> None:
    """Estimate one measurement's road and store it."""
    try:
        estimations.run_estimation(
            sessions(),
            get_settings(),
            estimation_id,
            stale_after_s=worker_settings.reaper_stale_s,
            delivery_id=_delivery_id(),
        )
    except SoftTimeLimitExceeded:
        # A recording too long for the limit would time out on every attempt: fail it now.
        estimations.fail_estimation(
            sessions(),
            estimation_id,
            f"the estimation exceeded the time limit of "
            f"{worker_settings.task_soft_time_limit_s:g} s",
        )


def _study_chunk(study_id: int, unit_index: int) -> None:
    """Simulate and store one chunk of one variant of a study."""
    try:
        studies.run_chunk(
            sessions(),
            get_settings(),
            study_id,
            unit_index,
            stale_after_s=worker_settings.reaper_stale_s,
            delivery_id=_delivery_id(),
        )
    except SoftTimeLimitExceeded:
        # A chunk too large for the limit would time out on every attempt: fail it now.
        studies.fail_study(
            sessions(),
            study_id,
            f"chunk unit {unit_index} exceeded the time limit of "
            f"{worker_settings.task_soft_time_limit_s:g} s; use a smaller chunk size",
        )


def _study_aggregate(study_id: int) -> None:
    """Build every variant's result and the study's study.json."""
    try:
        studies.aggregate(
            sessions(),
            get_settings(),
            study_id,
            stale_after_s=worker_settings.reaper_stale_s,
            delivery_id=_delivery_id(),
        )
    except SoftTimeLimitExceeded:
        studies.fail_study(
            sessions(),
            study_id,
            f"the aggregation exceeded the time limit of "
            f"{worker_settings.task_soft_time_limit_s:g} s",
        )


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
