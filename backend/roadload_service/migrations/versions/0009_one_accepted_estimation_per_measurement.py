"""One accepted estimation per measurement: duplicates un-accepted, then a partial unique index.

An upload is one drive, so at most one of its estimations is evidence
(`roadload_service.estimations.evidence`). Databases from before this rule may hold several
accepted estimations of one measurement; the newest acceptance (latest ``accepted_at``, then the
highest id) is kept, as re-accepting does today, and the others are marked not accepted, each
with an ``estimation.unaccept`` audit entry (no actor: the system did it). Then the index
``ux_estimations_accepted_measurement`` on ``measurement_id WHERE accepted_at IS NOT NULL`` (a
partial index, on SQLite and PostgreSQL alike) refuses a second one from any client.

The downgrade drops the index; the acceptances it took back stay taken back (the audit log
says which they were).

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-16 17:00:00.000000
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import UTC, datetime

import sqlalchemy as sa
from alembic import op

revision: str = "0009"
down_revision: str | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

INDEX = "ux_estimations_accepted_measurement"
WHERE = "accepted_at IS NOT NULL"

_estimations = sa.table(
    "estimations",
    sa.column("id", sa.Integer),
    sa.column("measurement_id", sa.Integer),
    sa.column("accepted_at", sa.DateTime(timezone=True)),
    sa.column("accepted_by", sa.Integer),
    sa.column("region_id", sa.Integer),
    sa.column("road_type", sa.String),
)
_audit = sa.table(
    "audit_log",
    sa.column("actor_id", sa.Integer),
    sa.column("action", sa.String),
    sa.column("object_type", sa.String),
    sa.column("object_id", sa.Integer),
    sa.column("detail", sa.JSON),
    sa.column("at", sa.DateTime(timezone=True)),
)


def _duplicates(conn: sa.Connection) -> list[tuple[int, int, int, int | None, str | None]]:
    """Return (estimation id, measurement id, kept id, region id, road type) to un-accept."""
    e = _estimations.c
    rows = conn.execute(
        sa.select(e.id, e.measurement_id, e.accepted_at, e.region_id, e.road_type)
        .where(e.accepted_at.is_not(None), e.measurement_id.is_not(None))
        .order_by(e.measurement_id, e.accepted_at.desc(), e.id.desc())
    ).all()
    out = []
    kept: dict[int, int] = {}
    for est_id, measurement_id, _, region_id, road_type in rows:
        if measurement_id not in kept:
            kept[measurement_id] = est_id  # the newest acceptance, by the order above
            continue
        out.append((est_id, measurement_id, kept[measurement_id], region_id, road_type))
    return out


def upgrade() -> None:
    """Un-accept all but the newest accepted estimation of each measurement; add the index."""
    conn = op.get_bind()
    now = datetime.now(UTC)
    for est_id, measurement_id, kept_id, region_id, road_type in _duplicates(conn):
        conn.execute(
            sa.update(_estimations)
            .where(_estimations.c.id == est_id)
            .values(accepted_at=None, accepted_by=None, region_id=None, road_type=None)
        )
        conn.execute(
            sa.insert(_audit).values(
                actor_id=None,
                action="estimation.unaccept",
                object_type="estimation",
                object_id=est_id,
                detail={
                    "measurement_id": measurement_id,
                    "replaced_by": kept_id,
                    "region_id": region_id,
                    "road_type": road_type,
                    "reason": "migration 0009: one accepted estimation per measurement, the "
                    "newest acceptance kept",
                },
                at=now,
            )
        )
    op.create_index(
        INDEX,
        "estimations",
        ["measurement_id"],
        unique=True,
        sqlite_where=sa.text(WHERE),
        postgresql_where=sa.text(WHERE),
    )


def downgrade() -> None:
    """Drop the partial unique index (un-accepted duplicates stay un-accepted)."""
    op.drop_index(INDEX, table_name="estimations")
