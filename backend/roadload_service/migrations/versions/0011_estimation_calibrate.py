"""Estimations may calibrate the vehicle from the recording (``estimations.calibrate``).

Existing estimations ran with the nominal vehicle, so they get ``false``.

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-16 17:45:00.000000
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0011"
down_revision: str | None = "0010"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Add ``estimations.calibrate`` (false for the estimations stored before)."""
    # A plain ADD COLUMN on every backend (as 0008): batch mode would copy the table, and on
    # SQLite (foreign keys on) dropping the old copy would run the ON DELETE actions of the
    # tables that name an estimation.
    op.add_column(
        "estimations",
        sa.Column("calibrate", sa.Boolean(), server_default=sa.false(), nullable=False),
    )


def downgrade() -> None:
    """Drop ``estimations.calibrate`` (native DROP COLUMN, SQLite >= 3.35, as 0008)."""
    op.drop_column("estimations", "calibrate")
