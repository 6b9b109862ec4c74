"""Status transitions of jobs, safe under concurrent workers and reapers.

Every transition out of an active status is a conditional ``UPDATE ... WHERE status IN
(active)``: two workers (or a worker and a reaper) racing to finish, fail or cancel the same job
cannot overwrite each other's terminal status; the first wins and the others change nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, TypeVar

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from roadload_service.db import utcnow
from roadload_service.jobs.liveness import is_stale
from roadload_service.jobs.models import Job, JobStatus

T = TypeVar("T")

__all__ = ["is_stale"]  # re-exported: the liveness rules live in `roadload_service.jobs.liveness`

ACTIVE = (JobStatus.QUEUED.value, JobStatus.RUNNING.value)
"""Statuses a job can still leave."""

TERMINAL = (JobStatus.SUCCEEDED.value, JobStatus.FAILED.value, JobStatus.CANCELLED.value)
"""Statuses a job never leaves."""

MAX_ERROR_CHARS = 2000
"""Longest error message stored (a traceback tail would drown the readable part)."""


class JobStateError(RuntimeError):
    """The job is not in a status that allows the operation (an HTTP 409)."""


class JobInputError(ValueError):
    """A job's inputs are invalid (a user-readable message; an HTTP 422).

    Parameters
    ----------
    message : str
        What is wrong, in the user's words.
    field : str, optional
        The canonical name of the input at fault (a body field or a setting), reported as the
        problem's ``errors[].field``; None when no one input is at fault.
    errors : sequence of (str or None, str), optional
        Every input at fault with its message when several are (``SettingsError.errors``);
        default: ``field`` and ``message`` alone.
    """

    def __init__(
        self,
        message: str,
        *,
        field: str | None = None,
        errors: Sequence[tuple[str | None, str]] | None = None,
    ) -> None:
        super().__init__(message)
        self.field = field
        self.errors = tuple(errors) if errors else ((field, message),)


class JobNotFoundError(LookupError):
    """No job subject (or a row it names: dataset version, vehicle...) with that id."""


def get_subject(session: Session, model: type[T], row_id: int, what: str) -> T:
    """Return the ``model`` row ``row_id`` (a campaign, an estimation...); else `JobNotFoundError`.

    ``what`` names the kind in the message: ``"no campaign 7"``.
    """
    row = session.get(model, row_id)
    if row is None:
        raise JobNotFoundError(f"no {what} {row_id}")
    return row


def _finish(session: Session, job_id: int, status: JobStatus, **values: object) -> bool:
    now = utcnow()
    result = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.status.in_(ACTIVE))
        .values(status=status.value, finished_at=now, heartbeat_at=now, **values)
        .execution_options(synchronize_session=False)
    )
    return bool(getattr(result, "rowcount", 0))


def mark_running(session: Session, job_id: int, *, attempts: int | None = None) -> bool:
    """Move a queued job to running (or refresh a running one); False if it has finished."""
    now = utcnow()
    values: dict[str, object] = {"status": JobStatus.RUNNING.value, "heartbeat_at": now}
    if attempts is not None:
        values["attempts"] = attempts
    result = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.status.in_(ACTIVE))
        .values(**values)
        .execution_options(synchronize_session=False)
    )
    session.execute(
        update(Job)
        .where(Job.id == job_id, Job.started_at.is_(None))
        .values(started_at=now)
        .execution_options(synchronize_session=False)
    )
    return bool(getattr(result, "rowcount", 0))


def heartbeat(session: Session, job_id: int, *, progress: float | None = None) -> None:
    """Record that the job is alive (and its progress, clipped to [0, 1]) while active."""
    values: dict[str, object] = {"heartbeat_at": utcnow()}
    if progress is not None:
        values["progress"] = min(1.0, max(0.0, float(progress)))
    session.execute(
        update(Job)
        .where(Job.id == job_id, Job.status.in_(ACTIVE))
        .values(**values)
        .execution_options(synchronize_session=False)
    )


def mark_succeeded(session: Session, job_id: int) -> bool:
    """Finish the job as succeeded (progress 1); False if it had already finished."""
    return _finish(session, job_id, JobStatus.SUCCEEDED, progress=1.0, error=None)


def mark_failed(session: Session, job_id: int, error: str) -> bool:
    """Finish the job as failed with a readable ``error``; False if it had already finished."""
    return _finish(session, job_id, JobStatus.FAILED, error=error[:MAX_ERROR_CHARS])


def mark_cancelled(session: Session, job_id: int) -> bool:
    """Finish the job as cancelled; False if it had already finished."""
    return _finish(session, job_id, JobStatus.CANCELLED)


def cancel(session: Session, job_id: int | None, what: str, error: type[JobStateError]) -> Job:
    """Request the cancel of the job ``job_id`` of ``what`` (e.g. "campaign 3") and commit.

    Raises
    ------
    JobStateError
        As ``error`` (the kind's own subclass): ``what`` has no job, or it has finished.
    """
    job = session.get(Job, job_id) if job_id is not None else None
    if job is None:
        raise error(f"{what} has no job")
    try:
        request_cancel(session, job)
    except JobStateError as exc:
        raise error(f"{what}: {exc}") from None
    session.commit()
    session.refresh(job)
    return job


def delete_subject(
    session: Session,
    subject: Any,
    what: str,
    error: type[JobStateError],
    *,
    refusal: str | None = None,
) -> None:
    """Delete a finished job's subject row (a campaign, a study...) and its job, and commit.

    The caller removes the subject's files afterwards: a failed commit must not leave a row
    whose files are gone.

    Parameters
    ----------
    subject : row
        The subject, with its ``job_id``; its own foreign keys decide what goes with it.
    what : str
        The subject in words, e.g. ``"study 4"``.
    error : type
        The kind's `JobStateError` subclass.
    refusal : str, optional
        A reason of the kind's own to refuse (e.g. another user's comparison uses it).

    Raises
    ------
    JobStateError
        As ``error``: the job is queued or running (its workers would write into a subject
        that is gone), or ``refusal`` was given.
    """
    job = session.get(Job, subject.job_id) if subject.job_id is not None else None
    if job is not None and job.status in ACTIVE:
        raise error(f"{what} is {job.status}; cancel it before deleting it")
    if refusal is not None:
        raise error(refusal)
    session.delete(subject)
    session.flush()
    if job is not None:
        session.delete(job)
    session.commit()


def mark_failed_of(session: Session, model: Any, row_id: int, error: str) -> bool:
    """Fail the job of row ``row_id`` of ``model`` with ``error`` (no-op if it has finished).

    ``model`` is a table with a ``job_id`` (a campaign, an estimation). Returns whether the
    job was failed by this call.
    """
    job_id = session.scalar(select(model.job_id).where(model.id == row_id))
    return job_id is not None and mark_failed(session, int(job_id), error)


def request_cancel(session: Session, job: Job) -> None:
    """Set the job's cooperative cancel flag (workers check it between situations).

    A job no worker has started yet is cancelled at once, as nothing would otherwise notice.

    Raises
    ------
    JobStateError
        If the job has already finished.
    """
    if job.status in TERMINAL:
        raise JobStateError(f"job {job.id} has already {job.status}; it cannot be cancelled")
    session.execute(
        update(Job)
        .where(Job.id == job.id)
        .values(cancel_requested=True)
        .execution_options(synchronize_session=False)
    )
    if job.status == JobStatus.QUEUED.value and job.started_at is None:
        mark_cancelled(session, job.id)
