"""Response bodies of the job list (admin) and of one job (its owner)."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel


class JobSubject(BaseModel):
    """What a job works on: ``GET /api/v1/{collection}/{id}`` (e.g. ``campaigns``, 5)."""

    collection: str
    id: int


class JobOut(BaseModel):
    """One background job, with what it works on (if anything)."""

    id: int
    kind: str
    status: str
    owner_id: int | None
    subject: JobSubject | None
    # The subject's id when it is a campaign (kept for clients written before `subject`).
    campaign_id: int | None
    progress: float
    attempts: int
    max_attempts: int
    cancel_requested: bool
    error: str | None
    created_at: datetime
    sent_at: datetime | None
    started_at: datetime | None
    heartbeat_at: datetime | None
    finished_at: datetime | None


class JobList(BaseModel):
    """A page of jobs, newest first."""

    items: list[JobOut]
    total: int
    limit: int
    offset: int
