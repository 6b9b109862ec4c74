"""Campaign tasks: delivery state (sent, heartbeat, attempts) of every chunk and aggregation.

The reaper (ARCHITECTURE.md, Jobs) needs to know, per task of a campaign, whether it was ever
handed to the broker, whether an attempt is alive and how many attempts started.

Revision ID: 0003
Revises: 0001
Create Date: 2026-12-12 09:10:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Create ``campaign_tasks``."""
    op.create_table(
        "campaign_tasks",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("campaign_id", sa.Integer(), nullable=False),
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("chunk_index", sa.Integer(), nullable=False),
        sa.Column("first_customer", sa.Integer(), nullable=False),
        sa.Column("last_customer", sa.Integer(), nullable=False),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("progress", sa.Double(), nullable=False),
        sa.Column("celery_task_id", sa.String(length=64), nullable=True),
        sa.Column("sent_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("heartbeat_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint("kind IN ('chunk', 'aggregate')", name=op.f("ck_campaign_tasks_kind")),
        sa.CheckConstraint(
            "chunk_index >= 0 AND first_customer >= 0 AND last_customer >= first_customer",
            name=op.f("ck_campaign_tasks_indices"),
        ),
        sa.CheckConstraint("attempts >= 0", name=op.f("ck_campaign_tasks_attempts")),
        sa.CheckConstraint(
            "progress >= 0 AND progress <= 1", name=op.f("ck_campaign_tasks_progress_range")
        ),
        sa.ForeignKeyConstraint(
            ["campaign_id"],
            ["campaigns.id"],
            name=op.f("fk_campaign_tasks_campaign_id_campaigns"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_campaign_tasks")),
        sa.UniqueConstraint(
            "campaign_id",
            "kind",
            "chunk_index",
            name=op.f("uq_campaign_tasks_campaign_id_kind_chunk_index"),
        ),
    )


def downgrade() -> None:
    """Drop ``campaign_tasks``."""
    op.drop_table("campaign_tasks")
