"""The schedule as a job kind (registered on import): one unit of work, ``run``.

A schedule's delivery state is its job's one `JobUnit`; the reaper's decisions, the claim and
the send are `roadload_service.jobs.kinds`' (the kind declares only its task and its argument,
the schedule's id), as an estimation's.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from roadload_service.jobs.kinds import UnitKind, reap_kind, register, unit_kind_spec
from roadload_service.jobs.models import Job, JobKind, JobUnit
from roadload_service.jobs.queue import TASK_SCHEDULE
from roadload_service.jobs.units import Sessions
from roadload_service.schedules.models import Schedule
from roadload_service.settings import Settings

UNIT = "run"
"""The name of a schedule's one unit of work."""


def _args(session: Session, job: Job, unit: JobUnit) -> tuple[Any, ...]:
    return (session.scalar(select(Schedule.id).where(Schedule.job_id == job.id)),)


KIND = UnitKind(
    name=JobKind.SCHEDULE.value,
    tasks={UNIT: TASK_SCHEDULE},
    args=_args,
    noun="schedule",
    sent_keys={UNIT: "schedules_sent"},
)

SCHEDULES = register(unit_kind_spec(KIND))


def reap(sessions: Sessions, settings: Settings, *, stale_after_s: float) -> dict[str, int]:
    """Reconcile the active schedules with reality (`roadload_service.jobs.kinds.reap_kind`).

    Returns
    -------
    dict
        Counts: ``schedules`` examined, ``schedules_sent``, ``schedules_failed``,
        ``schedules_cancelled``.
    """
    return reap_kind(sessions, settings, SCHEDULES, stale_after_s=stale_after_s)
