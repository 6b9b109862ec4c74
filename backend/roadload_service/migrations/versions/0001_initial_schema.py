"""Initial schema.

Users, API keys, regions and dataset versions, vehicles, measurements, jobs, campaigns and their
chunks, comparisons, the audit log; triggers keeping dataset versions immutable.

Revision ID: 0001
Revises:
Create Date: 2026-12-12 08:58:55.247532
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


# Frozen here rather than imported from the models: a migration is history and must produce the
# same schema whatever the code says later.
_IMMUTABLE_TABLES = ("dataset_versions", "dataset_road_stats", "dataset_usage")


def _dialect() -> str:
    # From the migration context, so ``--sql`` (offline) output gets the right statements too.
    return op.get_context().dialect.name


def _create_immutable_guard() -> None:
    dialect = _dialect()
    if dialect == "sqlite":
        for table in _IMMUTABLE_TABLES:
            for action in ("UPDATE", "DELETE"):
                op.execute(
                    f"CREATE TRIGGER {table}_no_{action.lower()} BEFORE {action} ON {table} "
                    f"BEGIN SELECT RAISE(ABORT, '{table} rows are immutable'); END"
                )
    elif dialect == "postgresql":
        # restrict_violation (SQLSTATE 23001) reaches clients as an integrity error.
        op.execute(
            "CREATE OR REPLACE FUNCTION roadload_refuse_change() RETURNS trigger "
            "LANGUAGE plpgsql AS $$ BEGIN RAISE EXCEPTION USING "
            "MESSAGE = TG_TABLE_NAME || ' rows are immutable', ERRCODE = 'restrict_violation'; "
            "END $$"
        )
        for table in _IMMUTABLE_TABLES:
            op.execute(
                f"CREATE TRIGGER {table}_immutable BEFORE UPDATE OR DELETE ON {table} "
                "FOR EACH ROW EXECUTE FUNCTION roadload_refuse_change()"
            )


def _drop_immutable_guard() -> None:
    dialect = _dialect()
    if dialect == "sqlite":
        for table in _IMMUTABLE_TABLES:
            for action in ("update", "delete"):
                op.execute(f"DROP TRIGGER IF EXISTS {table}_no_{action}")
    elif dialect == "postgresql":
        for table in _IMMUTABLE_TABLES:
            op.execute(f"DROP TRIGGER IF EXISTS {table}_immutable ON {table}")
        op.execute("DROP FUNCTION IF EXISTS roadload_refuse_change()")


def upgrade() -> None:
    """Create every table, index and the immutability triggers."""
    op.create_table(
        "regions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=64), nullable=False),
        sa.Column("description", sa.Text(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_regions")),
        sa.UniqueConstraint("name", name=op.f("uq_regions_name")),
    )
    op.create_table(
        "users",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("username", sa.String(length=64), nullable=False),
        sa.Column("password_hash", sa.String(length=255), nullable=False),
        sa.Column("role", sa.String(length=16), nullable=False),
        sa.Column("disabled", sa.Boolean(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint("role IN ('viewer', 'engineer', 'admin')", name=op.f("ck_users_role")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_users")),
        sa.UniqueConstraint("username", name=op.f("uq_users_username")),
    )
    op.create_table(
        "api_keys",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("owner_id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=128), nullable=False),
        sa.Column("key_hash", sa.String(length=64), nullable=False),
        sa.Column("prefix", sa.String(length=16), nullable=False),
        sa.Column("scope", sa.String(length=16), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("expires_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("revoked_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("last_used_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint("scope IN ('read', 'write', 'admin')", name=op.f("ck_api_keys_scope")),
        sa.ForeignKeyConstraint(
            ["owner_id"], ["users.id"], name=op.f("fk_api_keys_owner_id_users"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_api_keys")),
        sa.UniqueConstraint("key_hash", name=op.f("uq_api_keys_key_hash")),
    )
    op.create_index(op.f("ix_api_keys_owner_id"), "api_keys", ["owner_id"], unique=False)

    op.create_table(
        "audit_log",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("actor_id", sa.Integer(), nullable=True),
        sa.Column("action", sa.String(length=64), nullable=False),
        sa.Column("object_type", sa.String(length=64), nullable=False),
        sa.Column("object_id", sa.Integer(), nullable=True),
        sa.Column("detail", sa.JSON(), nullable=False),
        sa.Column("at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["actor_id"],
            ["users.id"],
            name=op.f("fk_audit_log_actor_id_users"),
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_audit_log")),
    )
    op.create_index(op.f("ix_audit_log_actor_id"), "audit_log", ["actor_id"], unique=False)
    op.create_index(op.f("ix_audit_log_at"), "audit_log", ["at"], unique=False)
    op.create_index(
        op.f("ix_audit_log_object_type_object_id"),
        "audit_log",
        ["object_type", "object_id"],
        unique=False,
    )

    op.create_table(
        "dataset_versions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("region_id", sa.Integer(), nullable=False),
        sa.Column("number", sa.Integer(), nullable=False),
        sa.Column("parent_id", sa.Integer(), nullable=True),
        sa.Column("author_id", sa.Integer(), nullable=True),
        sa.Column("reason", sa.Text(), nullable=False),
        sa.Column("source", sa.Text(), nullable=False),
        sa.Column("surveyed_customers", sa.Integer(), nullable=False),
        sa.Column("survey_path", sa.String(length=512), nullable=True),
        sa.Column("survey_sha256", sa.String(length=64), nullable=True),
        sa.Column("survey_respondents", sa.Integer(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint("number >= 1", name=op.f("ck_dataset_versions_number_positive")),
        sa.CheckConstraint(
            "surveyed_customers >= 1", name=op.f("ck_dataset_versions_surveyed_positive")
        ),
        sa.ForeignKeyConstraint(
            ["author_id"],
            ["users.id"],
            name=op.f("fk_dataset_versions_author_id_users"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["parent_id"],
            ["dataset_versions.id"],
            name=op.f("fk_dataset_versions_parent_id_dataset_versions"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["region_id"],
            ["regions.id"],
            name=op.f("fk_dataset_versions_region_id_regions"),
            ondelete="RESTRICT",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_dataset_versions")),
        sa.UniqueConstraint(
            "region_id", "number", name=op.f("uq_dataset_versions_region_id_number")
        ),
    )
    op.create_index(
        op.f("ix_dataset_versions_created_at"), "dataset_versions", ["created_at"], unique=False
    )

    op.create_table(
        "jobs",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("owner_id", sa.Integer(), nullable=True),
        sa.Column("progress", sa.Double(), nullable=False),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("max_attempts", sa.Integer(), nullable=False),
        sa.Column("heartbeat_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("cancel_requested", sa.Boolean(), nullable=False),
        sa.Column("celery_task_id", sa.String(length=64), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("sent_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint(
            "kind IN ('campaign', 'estimation', 'aggregation')", name=op.f("ck_jobs_kind")
        ),
        sa.CheckConstraint(
            "status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')",
            name=op.f("ck_jobs_status"),
        ),
        sa.CheckConstraint("attempts >= 0 AND max_attempts >= 1", name=op.f("ck_jobs_attempts")),
        sa.CheckConstraint("progress >= 0 AND progress <= 1", name=op.f("ck_jobs_progress_range")),
        sa.ForeignKeyConstraint(
            ["owner_id"], ["users.id"], name=op.f("fk_jobs_owner_id_users"), ondelete="SET NULL"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_jobs")),
    )
    op.create_index(op.f("ix_jobs_kind"), "jobs", ["kind"], unique=False)
    op.create_index(
        op.f("ix_jobs_owner_id_created_at"), "jobs", ["owner_id", "created_at"], unique=False
    )
    op.create_index(
        op.f("ix_jobs_status_created_at"), "jobs", ["status", "created_at"], unique=False
    )

    op.create_table(
        "measurements",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("owner_id", sa.Integer(), nullable=False),
        sa.Column("original_filename", sa.String(length=255), nullable=False),
        sa.Column("stored_path", sa.String(length=512), nullable=False),
        sa.Column("sha256", sa.String(length=64), nullable=False),
        sa.Column("size_bytes", sa.BigInteger(), nullable=False),
        sa.Column("format", sa.String(length=32), nullable=False),
        sa.Column("region_id", sa.Integer(), nullable=True),
        sa.Column("road_type", sa.String(length=16), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint(
            "road_type IS NULL OR "
            "road_type IN ('city', 'country', 'highway', 'mountain', 'off_road')",
            name=op.f("ck_measurements_road_type"),
        ),
        sa.CheckConstraint("size_bytes >= 0", name=op.f("ck_measurements_size_nonnegative")),
        sa.ForeignKeyConstraint(
            ["owner_id"],
            ["users.id"],
            name=op.f("fk_measurements_owner_id_users"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["region_id"],
            ["regions.id"],
            name=op.f("fk_measurements_region_id_regions"),
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_measurements")),
    )
    op.create_index(
        op.f("ix_measurements_owner_id_created_at"),
        "measurements",
        ["owner_id", "created_at"],
        unique=False,
    )
    op.create_index(op.f("ix_measurements_region_id"), "measurements", ["region_id"], unique=False)
    op.create_index(op.f("ix_measurements_sha256"), "measurements", ["sha256"], unique=False)

    op.create_table(
        "vehicles",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=128), nullable=False),
        sa.Column("owner_id", sa.Integer(), nullable=True),
        sa.Column("sprung_mass_0_kg", sa.Double(), nullable=False),
        sa.Column("sprung_mass_50_kg", sa.Double(), nullable=False),
        sa.Column("sprung_mass_100_kg", sa.Double(), nullable=False),
        sa.Column("unsprung_mass_kg", sa.Double(), nullable=False),
        sa.Column("suspension_stiffness_n_per_m", sa.Double(), nullable=False),
        sa.Column("suspension_damping_ns_per_m", sa.Double(), nullable=False),
        sa.Column("tyre_stiffness_n_per_m", sa.Double(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["owner_id"], ["users.id"], name=op.f("fk_vehicles_owner_id_users"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_vehicles")),
        sa.UniqueConstraint("owner_id", "name", name=op.f("uq_vehicles_owner_id_name")),
    )
    op.create_index(
        "uq_vehicles_shared_name",
        "vehicles",
        ["name"],
        unique=True,
        sqlite_where=sa.text("owner_id IS NULL"),
        postgresql_where=sa.text("owner_id IS NULL"),
    )

    op.create_table(
        "campaigns",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=128), nullable=False),
        sa.Column("owner_id", sa.Integer(), nullable=False),
        sa.Column("dataset_version_id", sa.Integer(), nullable=False),
        sa.Column("vehicle_id", sa.Integer(), nullable=True),
        sa.Column("vehicle_snapshot", sa.JSON(), nullable=False),
        sa.Column("vehicle_overrides", sa.JSON(), nullable=False),
        sa.Column("settings", sa.JSON(), nullable=False),
        sa.Column("seed", sa.BigInteger(), nullable=False),
        sa.Column("job_id", sa.Integer(), nullable=True),
        sa.Column("result_path", sa.String(length=512), nullable=True),
        sa.Column("chunk_count", sa.Integer(), nullable=False),
        sa.Column("parent_id", sa.Integer(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint("chunk_count >= 1", name=op.f("ck_campaigns_chunk_count_positive")),
        sa.CheckConstraint("seed >= 0", name=op.f("ck_campaigns_seed_nonnegative")),
        sa.ForeignKeyConstraint(
            ["dataset_version_id"],
            ["dataset_versions.id"],
            name=op.f("fk_campaigns_dataset_version_id_dataset_versions"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["job_id"], ["jobs.id"], name=op.f("fk_campaigns_job_id_jobs"), ondelete="SET NULL"
        ),
        sa.ForeignKeyConstraint(
            ["owner_id"],
            ["users.id"],
            name=op.f("fk_campaigns_owner_id_users"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["parent_id"],
            ["campaigns.id"],
            name=op.f("fk_campaigns_parent_id_campaigns"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["vehicle_id"],
            ["vehicles.id"],
            name=op.f("fk_campaigns_vehicle_id_vehicles"),
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_campaigns")),
        sa.UniqueConstraint("job_id", name=op.f("uq_campaigns_job_id")),
    )
    op.create_index(
        op.f("ix_campaigns_dataset_version_id"), "campaigns", ["dataset_version_id"], unique=False
    )
    op.create_index(
        op.f("ix_campaigns_owner_id_created_at"),
        "campaigns",
        ["owner_id", "created_at"],
        unique=False,
    )
    op.create_index(op.f("ix_campaigns_parent_id"), "campaigns", ["parent_id"], unique=False)

    op.create_table(
        "dataset_road_stats",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("version_id", sa.Integer(), nullable=False),
        sa.Column("road_type", sa.String(length=16), nullable=False),
        sa.Column("s0_mean_m3", sa.Double(), nullable=False),
        sa.Column("s0_std_m3", sa.Double(), nullable=False),
        sa.Column("theta_mean", sa.Double(), nullable=False),
        sa.Column("theta_std", sa.Double(), nullable=False),
        sa.Column("speed_mean_kmh", sa.Double(), nullable=False),
        sa.Column("speed_std_kmh", sa.Double(), nullable=False),
        sa.CheckConstraint(
            "road_type IN ('city', 'country', 'highway', 'mountain', 'off_road')",
            name=op.f("ck_dataset_road_stats_road_type"),
        ),
        sa.ForeignKeyConstraint(
            ["version_id"],
            ["dataset_versions.id"],
            name=op.f("fk_dataset_road_stats_version_id_dataset_versions"),
            ondelete="RESTRICT",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_dataset_road_stats")),
        sa.UniqueConstraint(
            "version_id", "road_type", name=op.f("uq_dataset_road_stats_version_id_road_type")
        ),
    )
    op.create_table(
        "dataset_usage",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("version_id", sa.Integer(), nullable=False),
        sa.Column("road_type", sa.String(length=16), nullable=False),
        sa.Column("payload", sa.String(length=8), nullable=False),
        sa.Column("percent", sa.Double(), nullable=False),
        sa.CheckConstraint(
            "payload IN ('0%', '50%', '100%')", name=op.f("ck_dataset_usage_payload")
        ),
        sa.CheckConstraint(
            "road_type IN ('city', 'country', 'highway', 'mountain', 'off_road')",
            name=op.f("ck_dataset_usage_road_type"),
        ),
        sa.ForeignKeyConstraint(
            ["version_id"],
            ["dataset_versions.id"],
            name=op.f("fk_dataset_usage_version_id_dataset_versions"),
            ondelete="RESTRICT",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_dataset_usage")),
        sa.UniqueConstraint(
            "version_id",
            "road_type",
            "payload",
            name=op.f("uq_dataset_usage_version_id_road_type_payload"),
        ),
    )
    op.create_table(
        "campaign_chunks",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("campaign_id", sa.Integer(), nullable=False),
        sa.Column("chunk_index", sa.Integer(), nullable=False),
        sa.Column("first_customer", sa.Integer(), nullable=False),
        sa.Column("last_customer", sa.Integer(), nullable=False),
        sa.Column("result_path", sa.String(length=512), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint(
            "chunk_index >= 0 AND first_customer >= 0 AND last_customer >= first_customer",
            name=op.f("ck_campaign_chunks_indices"),
        ),
        sa.ForeignKeyConstraint(
            ["campaign_id"],
            ["campaigns.id"],
            name=op.f("fk_campaign_chunks_campaign_id_campaigns"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_campaign_chunks")),
        sa.UniqueConstraint(
            "campaign_id", "chunk_index", name=op.f("uq_campaign_chunks_campaign_id_chunk_index")
        ),
    )
    op.create_table(
        "comparisons",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("owner_id", sa.Integer(), nullable=False),
        sa.Column("reference_campaign_id", sa.Integer(), nullable=False),
        sa.Column("design_quantile", sa.Double(), nullable=False),
        sa.Column("criterion", sa.String(length=64), nullable=False),
        sa.Column("campaign_ids", sa.JSON(), nullable=False),
        sa.Column("result", sa.JSON(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint(
            "design_quantile > 0 AND design_quantile < 1",
            name=op.f("ck_comparisons_design_quantile_range"),
        ),
        sa.ForeignKeyConstraint(
            ["owner_id"],
            ["users.id"],
            name=op.f("fk_comparisons_owner_id_users"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["reference_campaign_id"],
            ["campaigns.id"],
            name=op.f("fk_comparisons_reference_campaign_id_campaigns"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_comparisons")),
    )
    op.create_index(
        op.f("ix_comparisons_owner_id_created_at"),
        "comparisons",
        ["owner_id", "created_at"],
        unique=False,
    )
    op.create_index(
        op.f("ix_comparisons_reference_campaign_id"),
        "comparisons",
        ["reference_campaign_id"],
        unique=False,
    )
    _create_immutable_guard()


def downgrade() -> None:
    """Drop everything `upgrade` created."""
    _drop_immutable_guard()
    op.drop_index(op.f("ix_comparisons_reference_campaign_id"), table_name="comparisons")
    op.drop_index(op.f("ix_comparisons_owner_id_created_at"), table_name="comparisons")

    op.drop_table("comparisons")
    op.drop_table("campaign_chunks")
    op.drop_table("dataset_usage")
    op.drop_table("dataset_road_stats")
    op.drop_index(op.f("ix_campaigns_parent_id"), table_name="campaigns")
    op.drop_index(op.f("ix_campaigns_owner_id_created_at"), table_name="campaigns")
    op.drop_index(op.f("ix_campaigns_dataset_version_id"), table_name="campaigns")

    op.drop_table("campaigns")
    op.drop_index("uq_vehicles_shared_name", table_name="vehicles")

    op.drop_table("vehicles")
    op.drop_index(op.f("ix_measurements_sha256"), table_name="measurements")
    op.drop_index(op.f("ix_measurements_region_id"), table_name="measurements")
    op.drop_index(op.f("ix_measurements_owner_id_created_at"), table_name="measurements")

    op.drop_table("measurements")
    op.drop_index(op.f("ix_jobs_status_created_at"), table_name="jobs")
    op.drop_index(op.f("ix_jobs_owner_id_created_at"), table_name="jobs")
    op.drop_index(op.f("ix_jobs_kind"), table_name="jobs")

    op.drop_table("jobs")
    op.drop_index(op.f("ix_dataset_versions_created_at"), table_name="dataset_versions")

    op.drop_table("dataset_versions")
    op.drop_index(op.f("ix_audit_log_object_type_object_id"), table_name="audit_log")
    op.drop_index(op.f("ix_audit_log_at"), table_name="audit_log")
    op.drop_index(op.f("ix_audit_log_actor_id"), table_name="audit_log")

    op.drop_table("audit_log")
    op.drop_index(op.f("ix_api_keys_owner_id"), table_name="api_keys")

    op.drop_table("api_keys")
    op.drop_table("users")
    op.drop_table("regions")
