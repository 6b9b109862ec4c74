"""The measurements table; the files themselves live in the data directory."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import BigInteger, CheckConstraint, ForeignKey, Index, String, Text
from sqlalchemy.orm import Mapped, mapped_column

from roadload import ROAD_TYPES
from roadload_service.auth.models import username_of
from roadload_service.db import Base, IdPrimaryKey, one_of, utcnow


class Measurement(IdPrimaryKey, Base):
    """One uploaded file: where it is stored, its hash and what it was recorded on."""

    __tablename__ = "measurements"
    __table_args__ = (
        CheckConstraint(
            f"road_type IS NULL OR {one_of('road_type', ROAD_TYPES)}", name="road_type"
        ),
        CheckConstraint("size_bytes >= 0", name="size_nonnegative"),
        Index(None, "owner_id", "created_at"),
        Index(None, "region_id"),
        Index(None, "sha256"),
    )

    owner_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="RESTRICT"))
    owner_name: Mapped[str | None] = username_of(owner_id)
    original_filename: Mapped[str] = mapped_column(String(255))
    # Relative to the data directory, so the directory can move.
    stored_path: Mapped[str] = mapped_column(String(512))
    sha256: Mapped[str] = mapped_column(String(64))
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    format: Mapped[str] = mapped_column(String(32))
    region_id: Mapped[int | None] = mapped_column(ForeignKey("regions.id", ondelete="SET NULL"))
    road_type: Mapped[str | None] = mapped_column(String(16))
    # Free text from the uploader (revision 0004).
    notes: Mapped[str] = mapped_column(Text, default="", server_default="")
    # Revision 0006: how the file is read (CSV delimiter, decimal mark, sample rate, time
    # column), what the readers found in it (`roadload.Measurement.summary`) and the role →
    # channel map. NULL summary: stored before uploads were parsed.
    read_options: Mapped[dict[str, Any] | None]
    summary: Mapped[dict[str, Any] | None]
    channel_map: Mapped[dict[str, Any] | None]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
