"""Job kinds and the reaper that walks them all (ARCHITECTURE.md, Jobs).

A kind declares only what is its own: the table of its units (`UnitMixin` rows: a campaign's
tasks, or the generic `JobUnit`), which units of an active job still need work and how each is
sent (`Pending`), and the words of its report. Everything else — the liveness decision, the
broker probe, the claim, the send, the attempt limit, cancellation — is this module's, once.

`job_unit_kind` declares a kind on `JobUnit` rows from a few names: the units of work, an
optional aggregation that runs once every other unit is finished, and the task of each; the
kind's worker bodies use `add_units`, `send_new`, `finish` of `roadload_service.jobs.flow`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from roadload_service.db import run_transaction, utcnow
from roadload_service.jobs import service as jobs
from roadload_service.jobs.broker import waiting_task_ids
from roadload_service.jobs.liveness import Action, decide, is_alive, resend_reason
from roadload_service.jobs.models import Job, JobStatus, JobUnit, UnitMixin
from roadload_service.jobs.units import (
    Send,
    Sessions,
    UnitModel,
    claim,
    exhausted_message,
    send_and_record,
    state_of,
)
from roadload_service.metrics import resend as count_resend
from roadload_service.settings import Settings

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Pending:
    """A unit of an active job with no stored result, and how to send it."""

    unit: UnitMixin
    task: str
    args: tuple[Any, ...]
    sent_key: str
    """The report counter of its sends (e.g. ``"chunks_sent"``)."""
    what: str
    """The unit in words, for the error once its attempts are used up."""
    label: str
    """The unit's name for the metrics (``"chunk"``, ``"aggregate"``, ``"run"``)."""
    ready_at: datetime | None = None
    """When it became ready to send, if after its job's creation (an aggregation: when the last
    unit it waits for was stored). Its sender's grace counts from then, so the reaper does not
    race the unit that completes the set (harmless, the claim is conditional, but it takes the
    send from the process meant to make it)."""


@dataclass(frozen=True)
class JobKindSpec:
    """What a job kind declares for the protocol.

    Attributes
    ----------
    name : str
        Its ``jobs.kind``.
    model : type
        The table of its units.
    pending : callable
        ``(session, job) -> [Pending]``: the units that still need work, in sending order
        (e.g. the chunks, and the aggregation only once every chunk is stored).
    examined_key, failed_key, cancelled_key : str
        Report counters of jobs examined, failed and cancelled by the reaper.
    sent_keys : tuple of str
        Report counters of sends (every `Pending.sent_key` the kind uses).
    """

    name: str
    model: UnitModel
    pending: Callable[[Session, Job], Sequence[Pending]]
    examined_key: str
    failed_key: str
    cancelled_key: str
    sent_keys: tuple[str, ...]

    def empty_report(self) -> dict[str, int]:
        """Return the kind's report with every counter at 0."""
        keys = (self.examined_key, *self.sent_keys, self.failed_key, self.cancelled_key)
        return dict.fromkeys(keys, 0)


KINDS: dict[str, JobKindSpec] = {}
"""The registered kinds by ``jobs.kind``; the reaper walks all of them."""


def register(spec: JobKindSpec) -> JobKindSpec:
    """Register ``spec`` (again: replaced) and return it."""
    KINDS[spec.name] = spec
    return spec


def unregister(name: str) -> None:
    """Forget the kind ``name`` (a test's kind, after the test)."""
    KINDS.pop(name, None)


# -- the reaper ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Claimed:
    send: Send
    sent_key: str
    label: str
    reason: str


def _reap_job(
    session: Session,
    spec: JobKindSpec,
    job_id: int,
    waiting: set[str] | None,
    looked_at: datetime,
    stale_after_s: float,
) -> tuple[list[_Claimed], str | None]:
    # The job row locked first, as every attempt start does: no start commits in between.
    job = session.scalar(select(Job).where(Job.id == job_id).with_for_update())
    if job is None or job.status in jobs.TERMINAL:
        return [], None
    # Judged as of the look at the broker: a send after it was not there to be seen.
    now = looked_at
    pending = list(spec.pending(session, job))
    if job.cancel_requested:
        if not any(
            is_alive(state_of(p.unit, job, p.ready_at), now, stale_after_s) for p in pending
        ):
            jobs.mark_cancelled(session, job.id)
            return [], spec.cancelled_key
        return [], None
    sends: list[_Claimed] = []
    for item in pending:
        in_broker = None if waiting is None else item.unit.celery_task_id in waiting
        action = decide(
            state_of(item.unit, job, item.ready_at),
            now=now,
            in_broker=in_broker,
            max_attempts=job.max_attempts,
            stale_after_s=stale_after_s,
        )
        if action is Action.FAIL:
            jobs.mark_failed(session, job.id, exhausted_message(item.what, item.unit.attempts))
            return [], spec.failed_key
        if action is Action.SEND:
            task_id = claim(session, spec.model, item.unit, now)
            if task_id is not None:
                reason = resend_reason(state_of(item.unit, job, item.ready_at))
                send = Send(item.unit.id, item.task, item.args, task_id)
                sends.append(_Claimed(send, item.sent_key, item.label, reason))
    return sends, None


def reap_kind(
    sessions: Sessions, settings: Settings, spec: JobKindSpec, *, stale_after_s: float
) -> dict[str, int]:
    """Reconcile the active jobs of one kind with reality; return the kind's report.

    The broker is looked at once, before any job is read, so a unit sent after the look is
    never taken for lost. Per job, in one transaction: a cancel request with no live attempt
    cancels it; a unit the liveness decision calls lost is claimed, or fails the job at its
    attempt limit. The claimed units are then sent (a broker error stops the run: the claims
    are retried once stale).
    """
    report = spec.empty_report()
    looked_at = utcnow()
    waiting = waiting_task_ids(settings)
    with sessions() as session:
        ids = list(
            session.scalars(
                select(Job.id)
                .where(Job.kind == spec.name, Job.status.in_(jobs.ACTIVE))
                .order_by(Job.id)
            )
        )
    for job_id in ids:
        try:
            sends, outcome = run_transaction(
                sessions,
                lambda s, job_id=job_id: _reap_job(  # type: ignore[misc]
                    s, spec, job_id, waiting, looked_at, stale_after_s
                ),
            )
        except Exception:  # one broken job must not stop the reaper for the others
            log.exception("reaper: %s job %s", spec.name, job_id)
            continue
        report[spec.examined_key] += 1
        if outcome is not None:
            report[outcome] += 1
        if not sends:
            continue
        n = send_and_record(sessions, settings, spec.model, job_id, [c.send for c in sends])
        for claimed in sends[:n]:
            report[claimed.sent_key] += 1
            count_resend(spec.name, claimed.label, claimed.reason)
        if n < len(sends):
            return report  # the broker is down: the next run sends the rest
    if any(v for k, v in report.items() if k != spec.examined_key):
        log.info("reaper: %s", report)
    return report


def reap(sessions: Sessions, settings: Settings, *, stale_after_s: float) -> dict[str, int]:
    """Run `reap_kind` for every registered kind; return the merged reports."""
    report: dict[str, int] = {}
    for spec in list(KINDS.values()):
        try:
            report.update(reap_kind(sessions, settings, spec, stale_after_s=stale_after_s))
        except Exception:  # one kind's reaper failing must not hide the others' reports
            log.exception("reaper of %s jobs failed", spec.name)
    return report


# -- kinds on JobUnit rows ----------------------------------------------------------------------
@dataclass(frozen=True)
class UnitKind:
    """A kind on `JobUnit` rows: its units' tasks, an optional aggregation, its arguments.

    Attributes
    ----------
    name : str
        Its ``jobs.kind``.
    tasks : mapping
        Task name of each unit name (the aggregation's included).
    args : callable
        ``(session, job, unit) -> tuple``: the task's arguments (ids).
    aggregate : str, optional
        The unit name of the aggregation: pending only once every other unit is finished.
    noun : str
        The kind in words, for errors and report counters (``"estimation"``).
    """

    name: str
    tasks: Mapping[str, str]
    args: Callable[[Session, Job, JobUnit], tuple[Any, ...]]
    aggregate: str | None = None
    noun: str = ""
    sent_keys: Mapping[str, str] = field(default_factory=dict)

    def what(self, unit: JobUnit) -> str:
        """Return the unit in words."""
        noun = self.noun or self.name
        if unit.name == self.aggregate:
            return f"the {noun}'s aggregation"
        many = sum(1 for n in self.tasks if n != self.aggregate) > 1 or unit.index > 0
        return f"the {noun}'s {unit.name} {unit.index}" if many else f"the {noun}"


def units_of(session: Session, job_id: int) -> list[JobUnit]:
    """Return the units of a job, by name and index."""
    return list(
        session.scalars(
            select(JobUnit).where(JobUnit.job_id == job_id).order_by(JobUnit.name, JobUnit.index)
        )
    )


def pending_units(kind: UnitKind, session: Session, job: Job) -> list[Pending]:
    """Return the unfinished units of ``job``: the work first, the aggregation after it."""
    units = [u for u in units_of(session, job.id) if u.finished_at is None]
    work = [u for u in units if u.name != kind.aggregate]
    chosen = work or [u for u in units if u.name == kind.aggregate]
    noun = kind.noun or kind.name
    return [
        Pending(
            unit=u,
            task=kind.tasks[u.name],
            args=kind.args(session, job, u),
            sent_key=kind.sent_keys.get(u.name, f"{noun}s_sent"),
            what=kind.what(u),
            label=u.name,
        )
        for u in chosen
    ]


def unit_kind_spec(kind: UnitKind) -> JobKindSpec:
    """Return the `JobKindSpec` of a kind on `JobUnit` rows."""
    noun = kind.noun or kind.name
    sent = tuple(dict.fromkeys([*kind.sent_keys.values(), f"{noun}s_sent"]))
    return JobKindSpec(
        name=kind.name,
        model=JobUnit,
        pending=lambda session, job: pending_units(kind, session, job),
        examined_key=f"{noun}s",
        failed_key=f"{noun}s_{JobStatus.FAILED.value}",
        cancelled_key=f"{noun}s_{JobStatus.CANCELLED.value}",
        sent_keys=sent,
    )


def mark_unit_finished(session: Session, unit_id: int) -> None:
    """Record that a `JobUnit`'s work is stored (what completion and the reaper count)."""
    session.execute(
        update(JobUnit)
        .where(JobUnit.id == unit_id, JobUnit.finished_at.is_(None))
        .values(finished_at=utcnow(), progress=1.0)
        .execution_options(synchronize_session=False)
    )
