"""The schedules table: a proving-ground schedule derived from a succeeded campaign (issue 14).

A schedule's one unit of work is a generic `roadload_service.jobs.models.JobUnit` row of its
job (`roadload_service.schedules.scheduled`). The request is stored as checked (`events`,
`target`, `quantile`, `slopes`, `weights`), so the worker rebuilds the core's call from the
row alone; the schedule.json is a file under the data directory
(`roadload_service.schedules.storage`) that `result_path` names once succeeded.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import CheckConstraint, ForeignKey, Index, String
from sqlalchemy.orm import Mapped, mapped_column

from roadload_service.auth.models import username_of
from roadload_service.db import Base, IdPrimaryKey, one_of, utcnow

TARGETS = ("customer", "envelope")
"""What a schedule reproduces: the design customer's damage, or each criterion's quantile."""


class Schedule(IdPrimaryKey, Base):
    """A schedule request: the campaign it reproduces, the target and the events.

    ``events`` holds each event as checked: ``{name, road, speed_kmh, payload, lap_km}``, the
    road an ISO 8608 spec or ``estimation:<id>`` (an accepted estimation's profile, read by
    the worker).
    """

    __tablename__ = "schedules"
    __table_args__ = (
        CheckConstraint(one_of("target", TARGETS), name="target"),
        CheckConstraint("quantile IS NULL OR (quantile > 0 AND quantile < 1)", name="quantile"),
        Index(None, "owner_id", "created_at"),
        Index(None, "campaign_id"),
    )

    name: Mapped[str] = mapped_column(String(128), default="")
    owner_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="RESTRICT"))
    owner_name: Mapped[str | None] = username_of(owner_id)
    # SET NULL: deleting the campaign is its owner's right; a finished schedule keeps its
    # schedule.json, an unfinished one fails saying its campaign is gone.
    campaign_id: Mapped[int | None] = mapped_column(ForeignKey("campaigns.id", ondelete="SET NULL"))
    target: Mapped[str] = mapped_column(String(16), default="customer")
    # None: the campaign's design quantile.
    quantile: Mapped[float | None]
    # As submitted; None: the core's default slopes.
    slopes: Mapped[list[Any] | None]
    # {criterion: weight}; None: every criterion alike.
    weights: Mapped[dict[str, Any] | None]
    events: Mapped[list[Any]]
    job_id: Mapped[int | None] = mapped_column(
        ForeignKey("jobs.id", ondelete="SET NULL"), unique=True
    )
    result_path: Mapped[str | None] = mapped_column(String(512))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
