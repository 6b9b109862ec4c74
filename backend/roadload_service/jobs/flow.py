"""The life of a job on `JobUnit` rows: its units created, sent, finished, aggregated.

A kind's creation adds the job's units (`add_units`) in the transaction that creates the job,
commits, then sends them (`send_new`). A worker body counts its attempt
(`roadload_service.jobs.units.start_attempt`), reads its inputs, works, and stores its result
with `finish`, which also sends the kind's aggregation once every other unit is finished.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from contextlib import nullcontext

from sqlalchemy import select
from sqlalchemy.orm import Session

from roadload_service.db import run_transaction, utcnow
from roadload_service.jobs import service as jobs
from roadload_service.jobs.kinds import UnitKind, mark_unit_finished, units_of
from roadload_service.jobs.models import Job, JobUnit
from roadload_service.jobs.units import (
    Attempt,
    Send,
    Sessions,
    claim,
    new_task_id,
    send_and_record,
)
from roadload_service.settings import Settings


def add_units(session: Session, kind: UnitKind, job: Job, units: Sequence[tuple[str, int]]) -> None:
    """Add the units ``(name, index)`` of a new ``job``, the work units with their task ids.

    The task ids are chosen now, so a message sent before its send is recorded (a crash in
    between) is still recognised in the broker by the reaper.
    """
    for name, index in units:
        task_id = None if name == kind.aggregate else new_task_id()
        session.add(JobUnit(job_id=job.id, name=name, index=index, celery_task_id=task_id))
    session.flush()


def send_new(session: Session, settings: Settings, kind: UnitKind, job_id: int) -> int:
    """Send the committed, never-sent work units of a job; return how many were sent.

    Runs in the creator's ``session`` (committed by the record); a broker error leaves the rest
    to the reaper.
    """
    job = session.get(Job, job_id)
    if job is None:
        return 0
    sends = [
        Send(u.id, kind.tasks[u.name], kind.args(session, job, u), u.celery_task_id)
        for u in units_of(session, job_id)
        if u.name != kind.aggregate and u.sent_at is None and u.celery_task_id is not None
    ]
    session.commit()  # end the read: the record below is a transaction of its own
    return send_and_record(lambda: nullcontext(session), settings, JobUnit, job_id, sends)


def finish(
    sessions: Sessions,
    settings: Settings,
    kind: UnitKind,
    attempt: Attempt,
    store: Callable[[Session], None],
) -> bool:
    """Store an attempt's result with ``store(session)`` and mark its unit finished.

    The job succeeds when the unit is its aggregation, or its only unit; otherwise the
    aggregation is sent once every work unit is finished. Nothing is stored once the job was
    cancelled (it is marked so) or has finished. Returns whether the result was stored.
    """

    def work(session: Session) -> tuple[bool, bool]:
        job = session.scalar(select(Job).where(Job.id == attempt.job_id).with_for_update())
        if job is None or job.status in jobs.TERMINAL:
            return False, False
        if job.cancel_requested:
            jobs.mark_cancelled(session, job.id)
            return False, False
        unit = session.get(JobUnit, attempt.unit_id)
        if unit is None or unit.finished_at is not None:
            return False, False
        store(session)
        mark_unit_finished(session, unit.id)
        others_done = all(
            u.finished_at is not None
            for u in units_of(session, job.id)
            if u.id != unit.id and u.name != kind.aggregate
        )
        if unit.name == kind.aggregate or (kind.aggregate is None and others_done):
            jobs.mark_succeeded(session, job.id)
            return True, False
        return True, others_done and kind.aggregate is not None

    stored, aggregate_now = run_transaction(sessions, work)
    if aggregate_now:
        send_aggregate(sessions, settings, kind, attempt.job_id)
    return stored


def send_aggregate(sessions: Sessions, settings: Settings, kind: UnitKind, job_id: int) -> bool:
    """Send the job's aggregation once (claimed), if every work unit is finished."""

    def work(session: Session) -> list[Send]:
        job = session.scalar(select(Job).where(Job.id == job_id).with_for_update())
        if job is None or job.status in jobs.TERMINAL:
            return []
        units = units_of(session, job_id)
        if any(u.finished_at is None for u in units if u.name != kind.aggregate):
            return []
        sends = []
        for unit in units:
            if unit.name == kind.aggregate and unit.sent_at is None:
                task_id = claim(session, JobUnit, unit, utcnow())
                if task_id is not None:
                    args = kind.args(session, job, unit)
                    sends.append(Send(unit.id, kind.tasks[unit.name], args, task_id))
        return sends

    sends = run_transaction(sessions, work)
    return bool(sends) and send_and_record(sessions, settings, JobUnit, job_id, sends) > 0
