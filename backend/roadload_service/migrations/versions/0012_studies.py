"""Sensitivity studies (issue 13): the ``studies`` table.

A study's units of work are ``job_units`` rows of its job (migration 0010), so this adds one
table and nothing else; no stored row changes.

Revision ID: 0012
Revises: 0011
Create Date: 2026-12-16 23:30:00.000000
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0012"
down_revision: str | None = "0011"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Create ``studies`` and its indexes."""
    op.create_table(
        "studies",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=128), nullable=False),
        sa.Column("owner_id", sa.Integer(), nullable=False),
        sa.Column("dataset_version_id", sa.Integer(), nullable=False),
        sa.Column("vehicle_id", sa.Integer(), nullable=True),
        sa.Column("vehicle_snapshot", sa.JSON(), nullable=False),
        sa.Column("vehicle_overrides", sa.JSON(), nullable=False),
        sa.Column("settings", sa.JSON(), nullable=False),
        sa.Column("seed", sa.BigInteger(), nullable=False),
        sa.Column("factors", sa.JSON(), nullable=False),
        sa.Column("plan", sa.JSON(), nullable=False),
        sa.Column("chunk_size", sa.Integer(), nullable=False),
        sa.Column("reference_campaign_id", sa.Integer(), nullable=True),
        sa.Column("job_id", sa.Integer(), nullable=True),
        sa.Column("result_path", sa.String(length=512), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint("seed >= 0", name=op.f("ck_studies_seed_nonnegative")),
        sa.CheckConstraint("chunk_size >= 1", name=op.f("ck_studies_chunk_size_positive")),
        sa.ForeignKeyConstraint(
            ["owner_id"], ["users.id"], name=op.f("fk_studies_owner_id_users"), ondelete="RESTRICT"
        ),
        sa.ForeignKeyConstraint(
            ["dataset_version_id"],
            ["dataset_versions.id"],
            name=op.f("fk_studies_dataset_version_id_dataset_versions"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["vehicle_id"],
            ["vehicles.id"],
            name=op.f("fk_studies_vehicle_id_vehicles"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["reference_campaign_id"],
            ["campaigns.id"],
            name=op.f("fk_studies_reference_campaign_id_campaigns"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["job_id"], ["jobs.id"], name=op.f("fk_studies_job_id_jobs"), ondelete="SET NULL"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_studies")),
        sa.UniqueConstraint("job_id", name=op.f("uq_studies_job_id")),
    )
    op.create_index(
        op.f("ix_studies_owner_id_created_at"), "studies", ["owner_id", "created_at"], unique=False
    )
    op.create_index(
        op.f("ix_studies_dataset_version_id"), "studies", ["dataset_version_id"], unique=False
    )
    op.create_index(
        op.f("ix_studies_reference_campaign_id"),
        "studies",
        ["reference_campaign_id"],
        unique=False,
    )


def downgrade() -> None:
    """Drop ``studies`` (its jobs and their units stay, as a deleted kind's would)."""
    op.drop_index(op.f("ix_studies_reference_campaign_id"), table_name="studies")
    op.drop_index(op.f("ix_studies_dataset_version_id"), table_name="studies")
    op.drop_index(op.f("ix_studies_owner_id_created_at"), table_name="studies")
    op.drop_table("studies")
