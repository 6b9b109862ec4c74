"""The worker's tasks: ids in, call the service, done.

The logic (attempts, idempotence, storage, progress) lives in `roadload_service.campaigns.service`
and the numbers in `roadload`; a task only adapts Celery to them.
"""

from __future__ import annotations

import logging
import os
import threading
from typing import Any

from celery import current_task
from celery.exceptions import SoftTimeLimitExceeded
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from roadload_service.campaigns import service
from roadload_service.db import create_db_engine, session_factory
from roadload_service.estimations import service as estimations
from roadload_service.jobs.queue import TASK_AGGREGATE, TASK_CHUNK, TASK_ESTIMATION, TASK_REAP
from roadload_service.settings import get_settings
from roadload_worker.app import celery_app, worker_settings

_lock = threading.Lock()
_engine: tuple[int, Engine, sessionmaker[Session]] | None = None


def sessions() -> sessionmaker[Session]:
    """Return this process's session factory (one engine per process, made after the fork)."""
    global _engine
    with _lock:
        if _engine is None or _engine[0] != os.getpid():
            engine = create_db_engine(get_settings())
            _engine = (os.getpid(), engine, session_factory(engine))
        return _engine[2]


def forget_inherited_engine() -> None:
    """Drop, without closing, an engine inherited through fork.

    Closing the parent's pooled connections from a child would end the parent's sessions too
    (the sockets are shared); ``dispose(close=False)`` just lets go of them, as SQLAlchemy's
    guide on multiprocessing recommends.
    """
    global _engine
    with _lock:
        if _engine is not None and _engine[0] != os.getpid():
            _engine[1].dispose(close=False)
            _engine = None


def reap_now() -> dict[str, int]:
    """Run the reapers once (campaigns, then estimations) with the worker's threshold."""
    stale = worker_settings.reaper_stale_s
    report = service.reap(sessions(), get_settings(), stale_after_s=stale)
    try:
        report.update(estimations.reap(sessions(), get_settings(), stale_after_s=stale))
    except Exception:  # the estimations' reaper failing must not hide the campaigns' report
        logging.getLogger(__name__).exception("estimation reaper failed")
    return report


def sweep_now() -> dict[str, int]:
    """Delete files no row names, older than the worker's threshold."""
    from roadload_service.sweeper import sweep_orphans

    return sweep_orphans(sessions(), get_settings(), min_age_s=worker_settings.sweep_min_age_s)


def _delivery_id() -> str | None:
    """Return the Celery task id of the message being run (None outside a worker)."""
    request = getattr(current_task, "request", None)
    value = getattr(request, "id", None)
    return str(value) if value is not None else None


def _campaign_chunk(campaign_id: int, chunk_index: int) -> None:
    """Simulate and store one chunk of a campaign."""
    try:
        service.run_chunk(
            sessions(),
            get_settings(),
            campaign_id,
            chunk_index,
            stale_after_s=worker_settings.reaper_stale_s,
            delivery_id=_delivery_id(),
        )
    except SoftTimeLimitExceeded:
        # A chunk too large for the limit would time out on every attempt: fail it now.
        service.fail_campaign(
            sessions(),
            campaign_id,
            f"chunk {chunk_index} exceeded the time limit of "
            f"{worker_settings.task_soft_time_limit_s:g} s; use a smaller chunk size",
        )


def _campaign_aggregate(campaign_id: int) -> None:
    """Merge a campaign's chunks into its result."""
    try:
        service.aggregate(
            sessions(),
            get_settings(),
            campaign_id,
            stale_after_s=worker_settings.reaper_stale_s,
            delivery_id=_delivery_id(),
        )
    except SoftTimeLimitExceeded:
        service.fail_campaign(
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


def _jobs_reap() -> dict[str, Any]:
    """Reconcile the database with the broker once (also runs on a timer in every worker)."""
    return reap_now()


# Registered by call, not by decorator: Celery ships no type information, and an untyped
# decorator would erase the bodies' signatures for the type checker.
campaign_chunk = celery_app.task(name=TASK_CHUNK)(_campaign_chunk)
campaign_aggregate = celery_app.task(name=TASK_AGGREGATE)(_campaign_aggregate)
jobs_reap = celery_app.task(name=TASK_REAP)(_jobs_reap)
estimation_run = celery_app.task(name=TASK_ESTIMATION)(_estimation_run)
