"""The estimations table: one road estimated from one measurement, and its acceptance.

The estimated profile is an array, so it lives in an ``.npz`` file under the data directory
(`profile_path`); the statistics the dataset versions are built from are float64 columns.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import Boolean, CheckConstraint, ForeignKey, Index, String, false, text
from sqlalchemy.orm import Mapped, mapped_column

from roadload import PAYLOADS, ROAD_TYPES
from roadload_service.auth.models import username_of
from roadload_service.db import Base, IdPrimaryKey, one_of, utcnow

ACCEPTED_PER_MEASUREMENT_INDEX = "ux_estimations_accepted_measurement"
"""The partial unique index that keeps one accepted estimation per measurement."""


class Estimation(IdPrimaryKey, Base):
    """A road estimated from a measurement by a worker, and whether it was accepted.

    The vehicle is copied (`vehicle_snapshot`) so editing the vehicle later never changes what
    an estimation ran with. Once accepted, the region and road type it is evidence for are
    copied from its measurement (`region_id`, `road_type`), so later edits of the measurement
    do not move accepted evidence between regions.
    """

    __tablename__ = "estimations"
    __table_args__ = (
        CheckConstraint(one_of("payload", PAYLOADS), name="payload"),
        CheckConstraint(
            f"road_type IS NULL OR {one_of('road_type', ROAD_TYPES)}", name="road_type"
        ),
        CheckConstraint("accepted_at IS NULL OR region_id IS NOT NULL", name="accepted_region"),
        Index(None, "owner_id", "created_at"),
        Index(None, "measurement_id"),
        Index(None, "region_id", "road_type"),
        # One upload is one drive: at most one accepted estimation per measurement
        # (`roadload_service.estimations.evidence`; migration 0009).
        Index(
            ACCEPTED_PER_MEASUREMENT_INDEX,
            "measurement_id",
            unique=True,
            sqlite_where=text("accepted_at IS NOT NULL"),
            postgresql_where=text("accepted_at IS NOT NULL"),
        ),
    )

    owner_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="RESTRICT"))
    # SET NULL: deleting a recording keeps the statistics estimated (and accepted) from it.
    measurement_id: Mapped[int | None] = mapped_column(
        ForeignKey("measurements.id", ondelete="SET NULL")
    )
    vehicle_id: Mapped[int | None] = mapped_column(ForeignKey("vehicles.id", ondelete="SET NULL"))
    vehicle_snapshot: Mapped[dict[str, Any]]
    payload: Mapped[str] = mapped_column(String(8))
    smoother: Mapped[bool] = mapped_column(Boolean, default=False)
    time_varying: Mapped[bool] = mapped_column(Boolean, default=False)
    # Calibrate the vehicle from the recording (`roadload.estimate_road`'s ``calibrate``);
    # migration 0011. The calibration itself is part of `result`.
    calibrate: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false())
    job_id: Mapped[int | None] = mapped_column(
        ForeignKey("jobs.id", ondelete="SET NULL"), unique=True
    )
    # Unused since migration 0010 (which copied them into the estimation's `JobUnit`, where
    # the job protocol keeps every unit's delivery state); kept so a downgrade loses nothing.
    attempt_delivery_id: Mapped[str | None] = mapped_column(String(64))
    attempt_started_at: Mapped[datetime | None]
    # RoadEstimate.to_dict() (sections included), once succeeded.
    result: Mapped[dict[str, Any] | None]
    s0_m3: Mapped[float | None]
    # None when the section variances show no modulation (θ infinite).
    theta: Mapped[float | None]
    mean_speed_kmh: Mapped[float | None]
    profile_path: Mapped[str | None] = mapped_column(String(512))
    accepted_at: Mapped[datetime | None]
    accepted_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="RESTRICT"))
    accepted_by_name: Mapped[str | None] = username_of(accepted_by)
    region_id: Mapped[int | None] = mapped_column(ForeignKey("regions.id", ondelete="RESTRICT"))
    road_type: Mapped[str | None] = mapped_column(String(16))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
