"""The job list (admins) and one job (its owner or an admin): what the workers are doing.

The views know no job kind: what a job works on (its campaign, its estimation, ...) is found
through the tables that point at the ``jobs`` table (a ``job_id`` foreign key), read from the
declarative metadata, so a new kind shows up here without an import in either direction.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated

from fastapi import APIRouter, Query
from sqlalchemy import ColumnElement, Table, func, select
from sqlalchemy.orm import Session

from roadload_service.api.deps import PageDep, SessionDep, paginated
from roadload_service.api.errors import ProblemError
from roadload_service.auth.deps import Admin, Reader
from roadload_service.db import Base
from roadload_service.jobs.models import Job, JobKind, JobStatus
from roadload_service.jobs.schemas import JobList, JobOut, JobSubject

router = APIRouter(tags=["jobs"])

_SUBJECT_FIELDS = frozenset({"campaign_id", "subject"})


def subject_tables() -> list[Table]:
    """Return the tables whose rows a job works on: those with a ``job_id`` → ``jobs.id`` key.

    Read at call time, from every model imported so far (the app imports all of them with their
    routers).
    """
    found = []
    for table in Base.metadata.sorted_tables:
        column = table.c.get("job_id")
        if column is not None and any(
            fk.column.table.name == Job.__tablename__ for fk in column.foreign_keys
        ):
            found.append(table)
    return found


def _subjects(session: Session, job_ids: Sequence[int]) -> dict[int, JobSubject]:
    """Return what each of ``job_ids`` works on: one query per subject table, not per job."""
    if not job_ids:
        return {}
    subjects: dict[int, JobSubject] = {}
    for table in subject_tables():
        rows = session.execute(
            select(table.c.job_id, table.c.id).where(table.c.job_id.in_(list(job_ids)))
        )
        for job_id, subject_id in rows:
            subjects[int(job_id)] = JobSubject(collection=table.name, id=int(subject_id))
    return subjects


def _out(job: Job, subject: JobSubject | None) -> JobOut:
    fields = {
        name: getattr(job, name) for name in JobOut.model_fields if name not in _SUBJECT_FIELDS
    }
    campaign_id = subject.id if subject is not None and subject.collection == "campaigns" else None
    return JobOut(subject=subject, campaign_id=campaign_id, **fields)


@router.get(
    "/jobs",
    response_model=JobList,
    summary="Background jobs, newest first, filtered by status, kind and owner (admin).",
)
def list_jobs(
    principal: Admin,
    session: SessionDep,
    page: PageDep,
    status: Annotated[list[JobStatus] | None, Query(description="Any of these.")] = None,
    kind: Annotated[JobKind | None, Query()] = None,
    owner_id: Annotated[int | None, Query()] = None,
) -> dict[str, object]:
    """Return a page of matching jobs."""
    conditions: list[ColumnElement[bool]] = []
    if status:
        conditions.append(Job.status.in_([s.value for s in status]))
    if kind is not None:
        conditions.append(Job.kind == kind.value)
    if owner_id is not None:
        conditions.append(Job.owner_id == owner_id)
    total = int(session.scalar(select(func.count()).select_from(Job).where(*conditions)) or 0)
    jobs = list(
        session.scalars(
            select(Job)
            .where(*conditions)
            .order_by(Job.created_at.desc(), Job.id.desc())
            .limit(page.limit)
            .offset(page.offset)
        )
    )
    subjects = _subjects(session, [job.id for job in jobs])
    return paginated([_out(job, subjects.get(job.id)) for job in jobs], total, page)


@router.get(
    "/jobs/{job_id}",
    response_model=JobOut,
    summary="One background job (its owner, or an admin).",
)
def get_job(job_id: int, principal: Reader, session: SessionDep) -> JobOut:
    """Return the job, or 404.

    Another user's job is a 404 too, not a 403: whether a job id exists is nobody else's
    business. Jobs without an owner (system work) are visible to admins only.
    """
    job = session.get(Job, job_id)
    if job is None or not (principal.is_admin or job.owner_id == principal.user.id):
        raise ProblemError(404, f"no job {job_id}")
    return _out(job, _subjects(session, [job.id]).get(job.id))
