"""One job protocol: the generic units of work (``job_units``) and open job kinds.

Estimations keep their delivery state in a `JobUnit` row (before: split between the job and the
estimation row); the kinds of ``jobs.kind`` are registrations in the code, no longer a check.

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-16 17:00:00.000000
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0010"
down_revision: str | None = "0009"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_KIND_CHECK = "kind IN ('campaign', 'estimation', 'aggregation')"


def _sqlite_jobs_check(add: bool) -> None:
    # SQLite changes a table's checks only by copying the table, and dropping the old ``jobs``
    # would run its ON DELETE actions (every campaign and estimation would lose its job). A
    # CHECK constraint changes no stored byte: SQLite documents editing the schema text under
    # ``writable_schema`` for exactly this (https://sqlite.org/lang_altertable.html, section 7).
    bind = op.get_bind()
    sql = bind.exec_driver_sql(
        "SELECT sql FROM sqlite_master WHERE type = 'table' AND name = 'jobs'"
    ).scalar_one()
    if add:
        new = sql.replace(
            "CONSTRAINT ck_jobs_status",
            f"CONSTRAINT ck_jobs_kind CHECK ({_KIND_CHECK}), \n\tCONSTRAINT ck_jobs_status",
            1,
        )
    else:
        new = re.sub(r"CONSTRAINT ck_jobs_kind CHECK \([^()]*\([^()]*\)\),\s*", "", sql)
    if new == sql:
        return
    version = int(bind.exec_driver_sql("PRAGMA schema_version").scalar_one())
    bind.exec_driver_sql("PRAGMA writable_schema = ON")
    bind.exec_driver_sql(
        "UPDATE sqlite_master SET sql = ? WHERE type = 'table' AND name = 'jobs'", (new,)
    )
    bind.exec_driver_sql(f"PRAGMA schema_version = {version + 1}")
    bind.exec_driver_sql("PRAGMA writable_schema = OFF")


def upgrade() -> None:
    """Create ``job_units``, give every estimation its unit, drop the check on ``jobs.kind``."""
    op.create_table(
        "job_units",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("job_id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=32), nullable=False),
        sa.Column("index", sa.Integer(), nullable=False),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("progress", sa.Double(), nullable=False),
        sa.Column("celery_task_id", sa.String(length=64), nullable=True),
        sa.Column("attempt_delivery_id", sa.String(length=64), nullable=True),
        sa.Column("sent_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("heartbeat_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint("attempts >= 0", name=op.f("ck_job_units_attempts")),
        sa.CheckConstraint(
            "progress >= 0 AND progress <= 1", name=op.f("ck_job_units_progress_range")
        ),
        sa.ForeignKeyConstraint(
            ["job_id"], ["jobs.id"], name=op.f("fk_job_units_job_id_jobs"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_job_units")),
        sa.UniqueConstraint("job_id", "name", "index", name=op.f("uq_job_units_job_id_name_index")),
    )
    op.create_index(op.f("ix_job_units_job_id"), "job_units", ["job_id"], unique=False)
    # The state of each existing estimation's one unit, from where it was kept.
    op.execute(
        'INSERT INTO job_units (job_id, name, "index", finished_at, attempts, progress, '
        "celery_task_id, attempt_delivery_id, sent_at, started_at, heartbeat_at) "
        "SELECT j.id, 'run', 0, CASE WHEN j.status = 'succeeded' THEN j.finished_at END, "
        "j.attempts, j.progress, j.celery_task_id, e.attempt_delivery_id, j.sent_at, "
        "e.attempt_started_at, j.heartbeat_at "
        "FROM estimations e JOIN jobs j ON j.id = e.job_id"
    )
    if op.get_bind().dialect.name == "sqlite":
        _sqlite_jobs_check(add=False)
    else:
        op.drop_constraint(op.f("ck_jobs_kind"), "jobs", type_="check")


def downgrade() -> None:
    """Drop ``job_units`` and restore the check on ``jobs.kind`` (other kinds' jobs deleted)."""
    op.execute("DELETE FROM jobs WHERE kind NOT IN ('campaign', 'estimation', 'aggregation')")
    if op.get_bind().dialect.name == "sqlite":
        _sqlite_jobs_check(add=True)
    else:
        op.create_check_constraint(op.f("ck_jobs_kind"), "jobs", _KIND_CHECK)
    op.drop_index(op.f("ix_job_units_job_id"), table_name="job_units")
    op.drop_table("job_units")
