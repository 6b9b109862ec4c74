"""The job list, for admins: what the workers are doing and what failed."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from sqlalchemy import ColumnElement, Select, func, select

from roadload_service.api.deps import Admin, PageDep, SessionDep, paginated
from roadload_service.api.errors import ProblemError
from roadload_service.campaigns.models import Campaign
from roadload_service.jobs.models import Job, JobKind, JobStatus
from roadload_service.jobs.schemas import JobList, JobOut

router = APIRouter(tags=["admin"])


def _out(job: Job, campaign_id: int | None) -> JobOut:
    fields = {name: getattr(job, name) for name in JobOut.model_fields if name != "campaign_id"}
    return JobOut(campaign_id=campaign_id, **fields)


def _with_campaign() -> Select[Job, int]:
    # One query for the page: the campaign id comes with each job instead of a lookup per row.
    return select(Job, Campaign.id).outerjoin(Campaign, Campaign.job_id == Job.id)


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
    rows = session.execute(
        _with_campaign()
        .where(*conditions)
        .order_by(Job.created_at.desc(), Job.id.desc())
        .limit(page.limit)
        .offset(page.offset)
    ).all()
    return paginated([_out(job, cid) for job, cid in rows], total, page)


@router.get("/jobs/{job_id}", response_model=JobOut, summary="One background job (admin).")
def get_job(job_id: int, principal: Admin, session: SessionDep) -> JobOut:
    """Return the job, or 404."""
    row = session.execute(_with_campaign().where(Job.id == job_id)).one_or_none()
    if row is None:
        raise ProblemError(404, f"no job {job_id}")
    return _out(row[0], row[1])
