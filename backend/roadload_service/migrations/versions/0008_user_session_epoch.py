"""Users' session epochs and the leases of open event streams.

``users.session_epoch``: a password reset, a disable or a role change ends every session and
bearer token of the user. ``event_streams``: the per-user cap on Server-Sent Events streams.

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-16 16:45:00.000000
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Add ``users.session_epoch`` (0 for all, as old tokens carry none); ``event_streams``."""
    # A plain ADD COLUMN on every backend (SQLite supports it natively): batch mode would copy
    # the users table, and on SQLite (foreign keys on) dropping the old copy cascades to every
    # table that names a user.
    op.add_column(
        "users",
        sa.Column("session_epoch", sa.Integer(), server_default="0", nullable=False),
    )
    op.create_table(
        "event_streams",
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("user_id", sa.Integer(), nullable=False),
        sa.Column("opened_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("expires_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["user_id"],
            ["users.id"],
            name=op.f("fk_event_streams_user_id_users"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_event_streams")),
    )
    op.create_index(op.f("ix_event_streams_user_id"), "event_streams", ["user_id"], unique=False)


def downgrade() -> None:
    """Drop ``event_streams`` and ``users.session_epoch``."""
    op.drop_index(op.f("ix_event_streams_user_id"), table_name="event_streams")
    op.drop_table("event_streams")
    # Native DROP COLUMN (SQLite >= 3.35), for the same reason as above.
    op.drop_column("users", "session_epoch")
