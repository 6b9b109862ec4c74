"""The jobs table (ARCHITECTURE.md, Jobs): status, progress, attempts, heartbeat, error."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum

from sqlalchemy import Boolean, CheckConstraint, ForeignKey, Index, String, Text, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from roadload_service.db import Base, IdPrimaryKey, one_of, utcnow


class JobKind(StrEnum):
    """The job kinds of the service (the list's filter); the reaper walks the registered ones.

    The column is not constrained to these: a kind is a registration in
    `roadload_service.jobs.kinds` (migration 0010 dropped the check), so a new kind needs no
    schema change.
    """

    CAMPAIGN = "campaign"
    ESTIMATION = "estimation"
    AGGREGATION = "aggregation"
    STUDY = "study"
    SCHEDULE = "schedule"


class JobStatus(StrEnum):
    """Where a job is in its life."""

    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"


class Job(IdPrimaryKey, Base):
    """One unit of background work; the API and dashboard read status from here only.

    ``sent_at`` NULL with status queued means committed but never handed to the broker: the
    reaper sends it again. ``heartbeat_at`` older than a threshold while running counts as dead.
    """

    __tablename__ = "jobs"
    __table_args__ = (
        CheckConstraint(one_of("status", JobStatus), name="status"),
        CheckConstraint("progress >= 0 AND progress <= 1", name="progress_range"),
        CheckConstraint("attempts >= 0 AND max_attempts >= 1", name="attempts"),
        Index(None, "status", "created_at"),
        Index(None, "owner_id", "created_at"),
        Index(None, "kind"),
    )

    kind: Mapped[str] = mapped_column(String(16))
    status: Mapped[str] = mapped_column(String(16), default=JobStatus.QUEUED.value)
    # Nullable: system jobs (aggregations enqueued by the reaper) have no owner of their own.
    owner_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    progress: Mapped[float] = mapped_column(default=0.0)
    attempts: Mapped[int] = mapped_column(default=0)
    max_attempts: Mapped[int] = mapped_column(default=3)
    heartbeat_at: Mapped[datetime | None]
    error: Mapped[str | None] = mapped_column(Text)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    celery_task_id: Mapped[str | None] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    sent_at: Mapped[datetime | None]
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]


class UnitMixin:
    """The delivery state of one unit of work of a job (ARCHITECTURE.md, Jobs).

    Every job kind keeps one row of these columns per unit of work: a campaign its chunks and
    its aggregation (`campaign_tasks`), the other kinds a `JobUnit` each. The protocol of
    `roadload_service.jobs` reads and writes only these columns: the send (``sent_at``, and the
    Celery task id chosen before the send, ``celery_task_id``), the attempt (``attempts``,
    ``started_at``, ``attempt_delivery_id``), its life (``heartbeat_at``) and its progress.
    """

    id: Mapped[int] = mapped_column(primary_key=True)
    # Deliveries that started work (counted in their own committed step, before any input).
    attempts: Mapped[int] = mapped_column(default=0)
    # Fraction of the unit done by its current attempt.
    progress: Mapped[float] = mapped_column(default=0.0)
    # The task id of the last message sent for the unit, chosen before the send: the reaper
    # looks for it in the broker ("still waiting?") before sending again.
    celery_task_id: Mapped[str | None] = mapped_column(String(64))
    # The message whose delivery runs the current attempt: another message of the same unit
    # arriving while that attempt is alive is a duplicate, not a new attempt.
    attempt_delivery_id: Mapped[str | None] = mapped_column(String(64))
    sent_at: Mapped[datetime | None]
    started_at: Mapped[datetime | None]
    heartbeat_at: Mapped[datetime | None]


class JobUnit(UnitMixin, Base):
    """One unit of work of a job whose kind has no table of units of its own.

    ``name`` says what the unit does within its kind (e.g. ``"run"``, ``"aggregate"``), ``index``
    numbers units of one name; ``finished_at`` is set when the unit's work is stored, which is
    what completion and the reaper count.
    """

    __tablename__ = "job_units"
    # (``id``, the unit columns: `UnitMixin`.)
    __table_args__ = (
        UniqueConstraint("job_id", "name", "index"),
        CheckConstraint("attempts >= 0", name="attempts"),
        CheckConstraint("progress >= 0 AND progress <= 1", name="progress_range"),
        Index(None, "job_id"),
    )

    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(32))
    index: Mapped[int] = mapped_column(default=0)
    finished_at: Mapped[datetime | None]
