"""Tables of campaigns, campaign chunks and comparisons.

Results (per-customer damage arrays, quantile tables) are files under the data directory; the
rows hold their relative paths.
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any

from sqlalchemy import (
    BigInteger,
    CheckConstraint,
    ForeignKey,
    Index,
    String,
    UniqueConstraint,
)
from sqlalchemy.orm import Mapped, mapped_column

from roadload_service.auth.models import username_of
from roadload_service.db import Base, IdPrimaryKey, one_of, utcnow
from roadload_service.jobs.models import UnitMixin


class Campaign(IdPrimaryKey, Base):
    """A simulated campaign: one vehicle over one dataset version with given settings.

    The vehicle is copied (`vehicle_snapshot`, the ``vehicle.json`` form after overrides) so a
    later edit of the vehicle row never changes what a finished campaign ran with;
    `vehicle_id` only says where it came from.
    """

    __tablename__ = "campaigns"
    __table_args__ = (
        CheckConstraint("seed >= 0", name="seed_nonnegative"),
        CheckConstraint("chunk_count >= 1", name="chunk_count_positive"),
        Index(None, "owner_id", "created_at"),
        Index(None, "dataset_version_id"),
        Index(None, "parent_id"),
    )

    name: Mapped[str] = mapped_column(String(128), default="")
    owner_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="RESTRICT"))
    owner_name: Mapped[str | None] = username_of(owner_id)
    dataset_version_id: Mapped[int] = mapped_column(
        ForeignKey("dataset_versions.id", ondelete="RESTRICT")
    )
    vehicle_id: Mapped[int | None] = mapped_column(ForeignKey("vehicles.id", ondelete="SET NULL"))
    vehicle_snapshot: Mapped[dict[str, Any]]
    vehicle_overrides: Mapped[dict[str, Any]] = mapped_column(default=dict)
    # Canonical setting names of METHOD.md, as in result.json.
    settings: Mapped[dict[str, Any]]
    # numpy seeds go beyond 32 bits.
    seed: Mapped[int] = mapped_column(BigInteger)
    job_id: Mapped[int | None] = mapped_column(
        ForeignKey("jobs.id", ondelete="SET NULL"), unique=True
    )
    result_path: Mapped[str | None] = mapped_column(String(512))
    chunk_count: Mapped[int]
    # A variant (e.g. stiffer tyres) points at the campaign it varies.
    parent_id: Mapped[int | None] = mapped_column(ForeignKey("campaigns.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class CampaignChunk(IdPrimaryKey, Base):
    """The stored result of one chunk of customers, written once.

    Unique per (campaign, chunk index): a redelivered task that finishes twice cannot write a
    second row, and completion is decided by counting distinct rows (ARCHITECTURE.md, Jobs).
    """

    __tablename__ = "campaign_chunks"
    __table_args__ = (
        UniqueConstraint("campaign_id", "chunk_index"),
        CheckConstraint(
            "chunk_index >= 0 AND first_customer >= 0 AND last_customer >= first_customer",
            name="indices",
        ),
    )

    campaign_id: Mapped[int] = mapped_column(ForeignKey("campaigns.id", ondelete="CASCADE"))
    chunk_index: Mapped[int]
    # Inclusive range of the simulated-customer indices the chunk holds.
    first_customer: Mapped[int]
    last_customer: Mapped[int]
    # The chunk's float64 arrays, an .npz file relative to the data directory.
    result_path: Mapped[str] = mapped_column(String(512))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class Comparison(IdPrimaryKey, Base):
    """A comparison of campaigns against a reference at a design quantile."""

    __tablename__ = "comparisons"
    __table_args__ = (
        CheckConstraint(
            "design_quantile > 0 AND design_quantile < 1", name="design_quantile_range"
        ),
        Index(None, "owner_id", "created_at"),
        Index(None, "reference_campaign_id"),
    )

    owner_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="RESTRICT"))
    reference_campaign_id: Mapped[int] = mapped_column(
        ForeignKey("campaigns.id", ondelete="CASCADE")
    )
    design_quantile: Mapped[float]
    criterion: Mapped[str] = mapped_column(String(64))
    campaign_ids: Mapped[list[Any]]
    result: Mapped[dict[str, Any] | None]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class CampaignTaskKind(StrEnum):
    """What a campaign task does."""

    CHUNK = "chunk"
    AGGREGATE = "aggregate"


class CampaignTask(UnitMixin, Base):
    """The delivery state of one task of a campaign: a chunk of customers, or the aggregation.

    Created with the campaign (the chunk plan, plus one aggregation row with ``chunk_index``
    0), so the reaper can tell a task that was never sent (``sent_at`` NULL), one that is alive
    (a recent ``heartbeat_at``) and one whose worker died, and count the attempts of each.
    A chunk's *result* is its `CampaignChunk` row, never this one.
    """

    __tablename__ = "campaign_tasks"
    __table_args__ = (
        UniqueConstraint("campaign_id", "kind", "chunk_index"),
        CheckConstraint(one_of("kind", CampaignTaskKind), name="kind"),
        CheckConstraint(
            "chunk_index >= 0 AND first_customer >= 0 AND last_customer >= first_customer",
            name="indices",
        ),
        CheckConstraint("attempts >= 0", name="attempts"),
        CheckConstraint("progress >= 0 AND progress <= 1", name="progress_range"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    campaign_id: Mapped[int] = mapped_column(ForeignKey("campaigns.id", ondelete="CASCADE"))
    kind: Mapped[str] = mapped_column(String(16))
    chunk_index: Mapped[int]
    # Inclusive customer range (the aggregation row spans all customers).
    first_customer: Mapped[int]
    last_customer: Mapped[int]
    # attempts, progress, celery_task_id, attempt_delivery_id, sent_at, started_at,
    # heartbeat_at: the unit columns of the job protocol (`UnitMixin`).
