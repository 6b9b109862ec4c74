"""Proving-ground schedules (issue 14): the ``schedules`` table.

A schedule's one unit of work is a ``job_units`` row of its job (migration 0010), so this adds
one table and nothing else; no stored row changes.

Revision ID: 0013
Revises: 0012
Create Date: 2026-12-17 02:40:00.000000
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0013"
down_revision: str | None = "0012"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Create ``schedules`` and its indexes."""
    op.create_table(
        "schedules",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=128), nullable=False),
        sa.Column("owner_id", sa.Integer(), nullable=False),
        sa.Column("campaign_id", sa.Integer(), nullable=True),
        sa.Column("target", sa.String(length=16), nullable=False),
        sa.Column("quantile", sa.Double(), nullable=True),
        sa.Column("slopes", sa.JSON(), nullable=True),
        sa.Column("weights", sa.JSON(), nullable=True),
        sa.Column("events", sa.JSON(), nullable=False),
        sa.Column("job_id", sa.Integer(), nullable=True),
        sa.Column("result_path", sa.String(length=512), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint("target IN ('customer', 'envelope')", name=op.f("ck_schedules_target")),
        sa.CheckConstraint(
            "quantile IS NULL OR (quantile > 0 AND quantile < 1)",
            name=op.f("ck_schedules_quantile"),
        ),
        sa.ForeignKeyConstraint(
            ["owner_id"],
            ["users.id"],
            name=op.f("fk_schedules_owner_id_users"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["campaign_id"],
            ["campaigns.id"],
            name=op.f("fk_schedules_campaign_id_campaigns"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["job_id"], ["jobs.id"], name=op.f("fk_schedules_job_id_jobs"), ondelete="SET NULL"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_schedules")),
        sa.UniqueConstraint("job_id", name=op.f("uq_schedules_job_id")),
    )
    op.create_index(
        op.f("ix_schedules_owner_id_created_at"),
        "schedules",
        ["owner_id", "created_at"],
        unique=False,
    )
    op.create_index(op.f("ix_schedules_campaign_id"), "schedules", ["campaign_id"], unique=False)


def downgrade() -> None:
    """Drop ``schedules`` (its jobs and their units stay, as a deleted kind's would)."""
    op.drop_index(op.f("ix_schedules_campaign_id"), table_name="schedules")
    op.drop_index(op.f("ix_schedules_owner_id_created_at"), table_name="schedules")
    op.drop_table("schedules")
