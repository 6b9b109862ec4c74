"""Parsed uploads (read options, detected channels, channel map) and road estimations.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-12 11:45:00.000000
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_ROAD_TYPES = "'city', 'country', 'highway', 'mountain', 'off_road'"


def upgrade() -> None:
    """Add the parsing columns of ``measurements`` and create ``estimations``."""
    with op.batch_alter_table("measurements") as batch:
        batch.add_column(sa.Column("read_options", sa.JSON(), nullable=True))
        batch.add_column(sa.Column("summary", sa.JSON(), nullable=True))
        batch.add_column(sa.Column("channel_map", sa.JSON(), nullable=True))
    op.create_table(
        "estimations",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("owner_id", sa.Integer(), nullable=False),
        sa.Column("measurement_id", sa.Integer(), nullable=True),
        sa.Column("vehicle_id", sa.Integer(), nullable=True),
        sa.Column("vehicle_snapshot", sa.JSON(), nullable=False),
        sa.Column("payload", sa.String(length=8), nullable=False),
        sa.Column("smoother", sa.Boolean(), nullable=False),
        sa.Column("time_varying", sa.Boolean(), nullable=False),
        sa.Column("job_id", sa.Integer(), nullable=True),
        sa.Column("attempt_delivery_id", sa.String(length=64), nullable=True),
        sa.Column("attempt_started_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("result", sa.JSON(), nullable=True),
        sa.Column("s0_m3", sa.Double(), nullable=True),
        sa.Column("theta", sa.Double(), nullable=True),
        sa.Column("mean_speed_kmh", sa.Double(), nullable=True),
        sa.Column("profile_path", sa.String(length=512), nullable=True),
        sa.Column("accepted_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("accepted_by", sa.Integer(), nullable=True),
        sa.Column("region_id", sa.Integer(), nullable=True),
        sa.Column("road_type", sa.String(length=16), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint("payload IN ('0%', '50%', '100%')", name=op.f("ck_estimations_payload")),
        sa.CheckConstraint(
            f"road_type IS NULL OR road_type IN ({_ROAD_TYPES})",
            name=op.f("ck_estimations_road_type"),
        ),
        sa.CheckConstraint(
            "accepted_at IS NULL OR region_id IS NOT NULL",
            name=op.f("ck_estimations_accepted_region"),
        ),
        sa.ForeignKeyConstraint(
            ["owner_id"],
            ["users.id"],
            name=op.f("fk_estimations_owner_id_users"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["measurement_id"],
            ["measurements.id"],
            name=op.f("fk_estimations_measurement_id_measurements"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["vehicle_id"],
            ["vehicles.id"],
            name=op.f("fk_estimations_vehicle_id_vehicles"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["job_id"], ["jobs.id"], name=op.f("fk_estimations_job_id_jobs"), ondelete="SET NULL"
        ),
        sa.ForeignKeyConstraint(
            ["accepted_by"],
            ["users.id"],
            name=op.f("fk_estimations_accepted_by_users"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["region_id"],
            ["regions.id"],
            name=op.f("fk_estimations_region_id_regions"),
            ondelete="RESTRICT",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_estimations")),
        sa.UniqueConstraint("job_id", name=op.f("uq_estimations_job_id")),
    )
    op.create_index(
        op.f("ix_estimations_owner_id_created_at"),
        "estimations",
        ["owner_id", "created_at"],
        unique=False,
    )
    op.create_index(
        op.f("ix_estimations_measurement_id"), "estimations", ["measurement_id"], unique=False
    )
    op.create_index(
        op.f("ix_estimations_region_id_road_type"),
        "estimations",
        ["region_id", "road_type"],
        unique=False,
    )


def downgrade() -> None:
    """Drop ``estimations`` and the parsing columns of ``measurements``."""
    op.drop_index(op.f("ix_estimations_region_id_road_type"), table_name="estimations")
    op.drop_index(op.f("ix_estimations_measurement_id"), table_name="estimations")
    op.drop_index(op.f("ix_estimations_owner_id_created_at"), table_name="estimations")
    op.drop_table("estimations")
    with op.batch_alter_table("measurements") as batch:
        batch.drop_column("channel_map")
        batch.drop_column("summary")
        batch.drop_column("read_options")
