"""The delivery running a campaign task's current attempt.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-12 11:30:00.000000
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Add ``campaign_tasks.attempt_delivery_id``."""
    with op.batch_alter_table("campaign_tasks") as batch:
        batch.add_column(sa.Column("attempt_delivery_id", sa.String(length=64), nullable=True))


def downgrade() -> None:
    """Drop ``campaign_tasks.attempt_delivery_id``."""
    with op.batch_alter_table("campaign_tasks") as batch:
        batch.drop_column("attempt_delivery_id")
