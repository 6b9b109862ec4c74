"""The estimation as a job kind (registered on import): one unit of work, ``run``.

An estimation's delivery state is its job's one `JobUnit`; the reaper's decisions, the claim
and the send are `roadload_service.jobs.kinds`' (the kind declares only its task and its
argument, the estimation's id).
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from roadload_service.estimations.models import Estimation
from roadload_service.jobs.kinds import UnitKind, reap_kind, register, unit_kind_spec
from roadload_service.jobs.models import Job, JobKind, JobUnit
from roadload_service.jobs.queue import TASK_ESTIMATION
from roadload_service.jobs.units import Sessions
from roadload_service.settings import Settings

UNIT = "run"
"""The name of an estimation's one unit of work."""


def _args(session: Session, job: Job, unit: JobUnit) -> tuple[Any, ...]:
    return (session.scalar(select(Estimation.id).where(Estimation.job_id == job.id)),)


KIND = UnitKind(
    name=JobKind.ESTIMATION.value,
    tasks={UNIT: TASK_ESTIMATION},
    args=_args,
    noun="estimation",
    sent_keys={UNIT: "estimations_sent"},
)

ESTIMATIONS = register(unit_kind_spec(KIND))


def reap(sessions: Sessions, settings: Settings, *, stale_after_s: float) -> dict[str, int]:
    """Reconcile the active estimations with reality (`roadload_service.jobs.kinds.reap_kind`).

    Returns
    -------
    dict
        Counts: ``estimations`` examined, ``estimations_sent``, ``estimations_failed``,
        ``estimations_cancelled``.
    """
    return reap_kind(sessions, settings, ESTIMATIONS, stale_after_s=stale_after_s)
