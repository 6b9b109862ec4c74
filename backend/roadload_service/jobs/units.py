"""The job protocol on units of work: send and record, claim, attempt start, attempt failure.

Every function works on any table of `UnitMixin` rows (a campaign's tasks, `JobUnit`), and
every status change is a conditional UPDATE (as `roadload_service.jobs.service`):

* **send and record**: the Celery task id is chosen before the send and recorded with
  ``sent_at`` (a `claim`, or the creator's rows), so the reaper recognises the message in the
  broker; `send_and_record` sends, stops at the first broker error (the reaper sends the rest)
  and records the sends in one `db.run_transaction`.
* **claim**: ``sent_at`` moves from the value read to now, so of several senders (the chunk
  completing a campaign, reapers in every worker) exactly one sends.
* **attempt start** (`start_attempt`): in its own committed step, with the job row and then
  the unit row locked (``SELECT ... FOR UPDATE``; SQLite's writer lock does the same): a
  duplicate of a live attempt is dropped uncounted, an attempt over the limit fails the job,
  otherwise the attempt is counted. Inputs are read only afterwards, so a failing read can
  never roll the count back (`attempt_failed` records its error and fails the job at the limit).
"""

from __future__ import annotations

import logging
import uuid
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from kombu.exceptions import KombuError
from sqlalchemy import select, update
from sqlalchemy.orm import Session

from roadload_service.db import run_transaction, utcnow
from roadload_service.jobs import service as jobs
from roadload_service.jobs.liveness import UnitState, is_stale
from roadload_service.jobs.models import Job, JobUnit, UnitMixin
from roadload_service.jobs.queue import send_task
from roadload_service.metrics import attempt as count_attempt
from roadload_service.settings import Settings

log = logging.getLogger(__name__)

Sessions = Callable[[], AbstractContextManager[Session]]
"""A sessionmaker, or a factory handing out one open session (`db.run_transaction`)."""

UnitModel = type[UnitMixin]

BROKER_ERRORS: tuple[type[BaseException], ...] = (KombuError, OSError)
"""What a send raises when the broker is unreachable (after kombu's own retries)."""

DEFAULT_STALE_AFTER_S = 120.0
"""An attempt whose last sign of life (send or heartbeat) is older than this counts as dead."""


def _rowcount(result: Any) -> int:
    return int(getattr(result, "rowcount", 0) or 0)


def new_task_id() -> str:
    """Return a fresh Celery task id, to record before the message is sent."""
    return str(uuid.uuid4())


def state_of(unit: UnitMixin, job: Job, ready_at: datetime | None = None) -> UnitState:
    """Return what the liveness decision reads of ``unit``.

    Its creation time is its job's, or ``ready_at`` when it became ready to send later (an
    aggregation, once every chunk is stored): the grace of a unit never sent counts from there.
    """
    created = job.created_at if ready_at is None else max(job.created_at, ready_at)
    return UnitState(unit.sent_at, unit.started_at, unit.heartbeat_at, unit.attempts, created)


# -- sending ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Send:
    """One message to send for a unit, its task id already recorded on the unit."""

    unit_id: int
    task: str
    args: tuple[Any, ...]
    task_id: str


def claim(session: Session, model: UnitModel, unit: UnitMixin, now: datetime) -> str | None:
    """Claim the send of ``unit``: ``sent_at`` from the value read to ``now``, a new task id.

    Returns the task id to send with, or None when another sender claimed it first.
    """
    task_id = new_task_id()
    condition = model.sent_at.is_(None) if unit.sent_at is None else model.sent_at == unit.sent_at
    result = session.execute(
        update(model)
        .where(model.id == unit.id, condition)
        .values(sent_at=now, celery_task_id=task_id)
        .execution_options(synchronize_session=False)
    )
    return task_id if _rowcount(result) else None


def send_and_record(
    sessions: Sessions,
    settings: Settings,
    model: UnitModel,
    job_id: int,
    sends: Sequence[Send],
) -> int:
    """Send ``sends`` in order and record them; return how many reached the broker.

    A broker error stops the sending (the next would fail too) and is not raised: the units are
    committed, and the reaper sends what is left once the broker is back. The record sets
    ``sent_at`` of units sent for the first time (a claim has set it already) and the job's.
    """
    sent: list[int] = []
    for item in sends:
        try:
            send_task(settings, item.task, *item.args, task_id=item.task_id)
        except BROKER_ERRORS as exc:
            log.warning("job %s: broker unavailable (%s); the reaper will send", job_id, exc)
            break
        sent.append(item.unit_id)
    if not sent:
        return 0
    now = utcnow()

    def record(session: Session) -> None:
        # Writes only: on SQLite a transaction that starts by writing waits for the lock. The
        # job row first, then the units, the order of every writer of both (no deadlock with
        # a worker starting one of these units meanwhile on PostgreSQL).
        session.execute(
            update(Job)
            .where(Job.id == job_id, Job.sent_at.is_(None))
            .values(sent_at=now)
            .execution_options(synchronize_session=False)
        )
        session.execute(
            update(model)
            .where(model.id.in_(sent), model.sent_at.is_(None))
            .values(sent_at=now)
            .execution_options(synchronize_session=False)
        )

    run_transaction(sessions, record)
    return len(sent)


# -- attempts -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Attempt:
    """A counted attempt of one unit: its job, its row and its number (1 for the first)."""

    job_id: int
    unit_id: int
    number: int


def exhausted_message(what: str, attempts: int) -> str:
    """Return the error of a unit whose attempts are used up (``what``: "chunk 3 (...)")."""
    return (
        f"{what} did not finish in {attempts} attempts: its worker process died or exceeded "
        "the time limit each time"
    )


def start_attempt(
    sessions: Sessions,
    model: UnitModel,
    job_id: int,
    unit_id: int,
    *,
    delivery_id: str | None,
    stale_after_s: float,
    what: str,
    kind: str,
    unit_name: str,
    is_done: Callable[[Session], bool] | None = None,
) -> Attempt | None:
    """Count an attempt of one unit and mark its job running, in a committed step of its own.

    Parameters
    ----------
    sessions : sessionmaker
        Sessions of the application database.
    model : type
        The unit table (`UnitMixin` rows).
    job_id, unit_id : int
        The job and its unit this delivery runs.
    delivery_id : str, optional
        The Celery task id of this message (None: a direct call, a message of its own).
    stale_after_s : float
        The reaper's threshold: a started attempt that beat within it is alive.
    what : str
        The unit in words, for the error once its attempts are used up.
    kind, unit_name : str
        The job kind and the unit's name (``"campaign"``, ``"chunk"``), for the metrics.
    is_done : callable, optional
        Whether the unit's result is stored already (a redelivery): then nothing runs.

    Returns
    -------
    Attempt or None
        None when there is nothing to do: the job is gone or finished, the unit is done,
        another message's attempt of it is alive (a duplicate), the job was cancelled (then it
        is marked so) or the unit's attempts are used up (then the job fails).
    """

    def work(session: Session) -> Attempt | None:
        # The job first, then the unit: every writer of both locks them in this order.
        job = session.scalar(select(Job).where(Job.id == job_id).with_for_update())
        if job is None or job.status in jobs.TERMINAL:
            return None
        if is_done is not None and is_done(session):
            return None
        unit = session.scalar(select(model).where(model.id == unit_id).with_for_update())
        if unit is None:
            return None
        if job.cancel_requested:
            jobs.mark_cancelled(session, job.id)
            return None
        now = utcnow()
        running_elsewhere = (
            unit.started_at is not None
            and (delivery_id is None or unit.attempt_delivery_id != delivery_id)
            and not is_stale(unit.heartbeat_at, now, stale_after_s)
        )
        if running_elsewhere:
            # The live attempt stores the result; a second copy would double the work and,
            # counted, could exhaust the limit of a healthy unit. The same message delivered
            # again, by contrast, means its previous attempt died (late acknowledgement).
            log.info(
                "job %s unit %s: attempt of message %s is alive; duplicate %s dropped",
                job_id,
                unit_id,
                unit.attempt_delivery_id,
                delivery_id,
            )
            return None
        if unit.attempts >= job.max_attempts:
            jobs.mark_failed(session, job.id, exhausted_message(what, unit.attempts))
            return None
        number = unit.attempts + 1
        session.execute(
            update(model)
            .where(model.id == unit_id)
            .values(
                attempts=number,
                attempt_delivery_id=delivery_id,
                started_at=now,
                heartbeat_at=now,
                progress=0.0,
            )
            .execution_options(synchronize_session=False)
        )
        # The job's count is the largest of its units' (a raise only: no update is lost).
        session.execute(
            update(Job)
            .where(Job.id == job_id, Job.attempts < number)
            .values(attempts=number)
            .execution_options(synchronize_session=False)
        )
        jobs.mark_running(session, job_id)
        return Attempt(job_id, unit_id, number)

    attempt = run_transaction(sessions, work)
    if attempt is not None:
        count_attempt(kind, unit_name)
    return attempt


def start_subject_unit(
    sessions: Sessions,
    subject: Any,
    subject_id: int,
    *,
    delivery_id: str | None,
    stale_after_s: float,
    noun: str,
    kind: str,
    unit_name: str,
) -> Attempt | None:
    """`start_attempt` for a kind of one named unit per job (an estimation, a schedule).

    Finds the `JobUnit` named ``unit_name`` of the job of ``subject`` row ``subject_id`` (its
    table has a ``job_id``); None, with a warning, when the subject is gone (deleted while its
    message waited).

    Parameters
    ----------
    subject : type
        The subject table, e.g. ``Schedule``.
    noun : str
        The kind in words (``"schedule"``), for the log and the attempt's error.
    kind, unit_name : str
        As for `start_attempt`.
    """
    with sessions() as session:
        found = session.execute(
            select(JobUnit.job_id, JobUnit.id)
            .join(subject, subject.job_id == JobUnit.job_id)
            .where(subject.id == subject_id, JobUnit.name == unit_name)
        ).one_or_none()
    if found is None:
        log.warning("%s %s does not exist; task dropped", noun, subject_id)
        return None
    return start_attempt(
        sessions,
        JobUnit,
        int(found[0]),
        int(found[1]),
        delivery_id=delivery_id,
        stale_after_s=stale_after_s,
        what=f"the {noun}",
        kind=kind,
        unit_name=unit_name,
    )


def attempt_failed(sessions: Sessions, model: UnitModel, attempt: Attempt, error: str) -> bool:
    """Record that ``attempt`` failed with ``error`` (its inputs could not be read, say).

    At the job's attempt limit the job fails with ``error``; before it the error is recorded on
    the still active job and the attempt is marked over (no heartbeat), so the reaper sends the
    unit again at its next run. Returns whether the job failed.
    """

    def work(session: Session) -> bool:
        job = session.scalar(select(Job).where(Job.id == attempt.job_id).with_for_update())
        if job is None or job.status in jobs.TERMINAL:
            return False
        if attempt.number >= job.max_attempts:
            return jobs.mark_failed(
                session, job.id, f"{error} (attempt {attempt.number} of {job.max_attempts})"
            )
        session.execute(
            update(Job)
            .where(Job.id == job.id, Job.status.in_(jobs.ACTIVE))
            .values(error=f"attempt {attempt.number}: {error}"[: jobs.MAX_ERROR_CHARS])
            .execution_options(synchronize_session=False)
        )
        session.execute(
            update(model)
            .where(model.id == attempt.unit_id)
            .values(heartbeat_at=None)
            .execution_options(synchronize_session=False)
        )
        return False

    failed = run_transaction(sessions, work)
    log.error("job %s attempt %s failed: %s", attempt.job_id, attempt.number, error)
    return failed


def finish_unit(session: Session, model: UnitModel, unit_id: int) -> None:
    """Record the end of a unit's attempt (progress 1, a last beat)."""
    session.execute(
        update(model)
        .where(model.id == unit_id)
        .values(progress=1.0, heartbeat_at=utcnow())
        .execution_options(synchronize_session=False)
    )
