from __future__ import annotations

from collections.abc import Callable

from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect

from roadload_service.db import create_db_engine
from roadload_service.migrations import current_revision, downgrade, head_revision, upgrade
from roadload_service.models import metadata
from roadload_service.settings import Settings


def _tables(settings: Settings) -> set[str]:
    engine = create_db_engine(settings)
    try:
        return set(inspect(engine).get_table_names())
    finally:
        engine.dispose()


def test_upgrade_to_head_matches_the_models(fresh_db: Callable[[], Settings]) -> None:
    settings = fresh_db()
    upgrade(settings)
    assert current_revision(settings) == head_revision()
    assert _tables(settings) == set(metadata.tables) | {"alembic_version"}
    engine = create_db_engine(settings)
    try:
        with engine.connect() as conn:
            context = MigrationContext.configure(conn, opts={"compare_type": True})
            diff = compare_metadata(context, metadata)
    finally:
        engine.dispose()
    assert diff == []


def test_downgrade_to_base_removes_everything(fresh_db: Callable[[], Settings]) -> None:
    settings = fresh_db()
    upgrade(settings)
    downgrade(settings, "base")
    assert _tables(settings) <= {"alembic_version"}
    assert current_revision(settings) is None
    # and the round trip works again (the triggers and function were dropped too)
    upgrade(settings)
    assert current_revision(settings) == head_revision()


def test_schema_comparison_has_teeth(fresh_db: Callable[[], Settings]) -> None:
    # The empty diff above means something only if a real difference shows up.
    settings = fresh_db()
    upgrade(settings)
    engine = create_db_engine(settings)
    try:
        with engine.begin() as conn:
            conn.exec_driver_sql("DROP INDEX ix_jobs_kind")
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), metadata)
    finally:
        engine.dispose()
    assert [d[0] for d in diff] == ["add_index"]


def test_0007_adds_and_removes_the_revocation_and_rate_bucket_tables(
    fresh_db: Callable[[], Settings],
) -> None:
    settings = fresh_db()
    new = {"revoked_tokens", "rate_buckets"}
    upgrade(settings, "0006")
    assert not new & _tables(settings)
    upgrade(settings, "0007")
    assert new <= _tables(settings)
    engine = create_db_engine(settings)
    try:
        indexes = {
            table: {ix["name"] for ix in inspect(engine).get_indexes(table)} for table in new
        }
    finally:
        engine.dispose()
    assert indexes == {
        "revoked_tokens": {"ix_revoked_tokens_expires_at"},
        "rate_buckets": {"ix_rate_buckets_updated_at"},
    }
    downgrade(settings, "0006")
    assert not new & _tables(settings)
    assert current_revision(settings) == "0006"
