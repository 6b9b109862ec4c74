"""The studies table: a baseline campaign and its one-at-a-time variations (issue 13).

A study's units of work are generic `roadload_service.jobs.models.JobUnit` rows of its job
(`roadload_service.studies.scheduled`); its plan (`roadload.StudyPlan.to_dict`) fixes every
variant's resolved settings, so the units, the progress and the result can be rebuilt from
the row alone. The arrays and documents are files under the data directory
(`roadload_service.studies.storage`); `result_path` names the study.json once succeeded.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import BigInteger, CheckConstraint, ForeignKey, Index, String
from sqlalchemy.orm import Mapped, mapped_column

from roadload_service.auth.models import username_of
from roadload_service.db import Base, IdPrimaryKey, utcnow


class Study(IdPrimaryKey, Base):
    """A sensitivity study: the baseline's settings, its factors and the plan made of them.

    The base vehicle is copied (`vehicle_snapshot`, vehicle.json form *before* the overrides
    and the vehicle factors, which the plan applies per variant), so editing the vehicle later
    never changes what a study ran with.
    """

    __tablename__ = "studies"
    __table_args__ = (
        CheckConstraint("seed >= 0", name="seed_nonnegative"),
        CheckConstraint("chunk_size >= 1", name="chunk_size_positive"),
        Index(None, "owner_id", "created_at"),
        Index(None, "dataset_version_id"),
        Index(None, "reference_campaign_id"),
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
    # The baseline's resolved settings, canonical names (as result.json's ``settings``).
    settings: Mapped[dict[str, Any]]
    # numpy seeds go beyond 32 bits.
    seed: Mapped[int] = mapped_column(BigInteger)
    # The factors as submitted: [{"name": ..., "levels": [...]}].
    factors: Mapped[list[Any]]
    # roadload.StudyPlan.to_dict(): every variant's resolved settings.
    plan: Mapped[dict[str, Any]]
    # Simulated customers per chunk unit; with the plan it fixes every unit's customer range.
    chunk_size: Mapped[int]
    # A finished campaign the variants' life ratio is given to. SET NULL: deleting that
    # campaign is its owner's right; a study aggregated afterwards reports no such ratio.
    reference_campaign_id: Mapped[int | None] = mapped_column(
        ForeignKey("campaigns.id", ondelete="SET NULL")
    )
    job_id: Mapped[int | None] = mapped_column(
        ForeignKey("jobs.id", ondelete="SET NULL"), unique=True
    )
    result_path: Mapped[str | None] = mapped_column(String(512))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
