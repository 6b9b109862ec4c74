"""Job admission: how many queued or running jobs a user may have (``max_active_jobs_per_user``).

Every job kind's submission counts against it (`check_active_jobs`); the rate of submissions
is the HTTP layer's token bucket (`roadload_service.api.limits.check_submit_rate`).
"""

from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from roadload_service.api.errors import ProblemError
from roadload_service.api.limits import too_many
from roadload_service.jobs.models import Job, JobStatus
from roadload_service.settings import Settings

ACTIVE_JOBS_RETRY_AFTER_S = 30
"""``Retry-After`` of a refusal for too many active jobs: how long a job takes to finish is not
known at submission, so clients are told to come back after a typical chunk's time."""

_ACTIVE = (JobStatus.QUEUED.value, JobStatus.RUNNING.value)


def active_jobs(session: Session, user_id: int) -> int:
    """Return how many of ``user_id``'s jobs are queued or running."""
    query = select(func.count()).select_from(Job)
    count = session.scalar(query.where(Job.owner_id == user_id, Job.status.in_(_ACTIVE)))
    return int(count or 0)


def too_many_active(active: int, limit: int) -> ProblemError:
    """Return the 429 refusing one more active job (``Retry-After``, the limit, its setting)."""
    return too_many(
        f"you have {active} queued or running jobs and the limit is {limit} "
        "(ROADLOAD_MAX_ACTIVE_JOBS_PER_USER; a comparison being computed counts as one): wait "
        "for one to finish or cancel one",
        ACTIVE_JOBS_RETRY_AFTER_S,
        limit=limit,
        active=active,
        setting="ROADLOAD_MAX_ACTIVE_JOBS_PER_USER",
    )


def check_active_jobs(
    session: Session, settings: Settings, user_id: int, computing: int = 0
) -> None:
    """Refuse a new job while the user has ``max_active_jobs_per_user`` queued or running.

    ``computing`` is the user's comparisons this process is computing (each counts as one).

    Raises
    ------
    ProblemError
        429 with ``Retry-After`` (`ACTIVE_JOBS_RETRY_AFTER_S`).
    """
    limit = settings.max_active_jobs_per_user
    active = active_jobs(session, user_id) + computing
    if active >= limit:
        raise too_many_active(active, limit)
