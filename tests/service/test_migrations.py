from __future__ import annotations

from collections.abc import Callable

from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect, text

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


def test_0009_keeps_the_newest_acceptance_of_a_measurement_and_adds_the_index(
    fresh_db: Callable[[], Settings],
) -> None:
    # Before 0009 one upload could be accepted as evidence many times (issue 10).
    from datetime import UTC, datetime, timedelta

    from sqlalchemy import JSON, select
    from sqlalchemy import column as sa_column
    from sqlalchemy import table as sa_table
    from sqlalchemy.orm import Session

    from roadload import DEFAULT_VEHICLE
    from roadload_service.audit.models import AuditEntry
    from roadload_service.auth.models import User
    from roadload_service.datasets.models import Region
    from roadload_service.estimations.models import ACCEPTED_PER_MEASUREMENT_INDEX, Estimation
    from roadload_service.measurements.models import Measurement

    settings = fresh_db()
    upgrade(settings, "0008")
    engine = create_db_engine(settings)
    t0 = datetime(2026, 12, 1, tzinfo=UTC)
    try:
        with Session(engine) as session:
            user = User(username="u", password_hash="x", role="engineer")
            region = Region(name="R")
            session.add_all([user, region])
            session.flush()
            m1, m2 = (
                Measurement(
                    owner_id=user.id,
                    original_filename=f"{n}.csv",
                    stored_path=f"measurements/{n}.csv",
                    sha256=str(n) * 64,
                    size_bytes=1,
                    format="csv",
                )
                for n in (1, 2)
            )
            session.add_all([m1, m2])
            session.flush()

            # The table as of 0008 (the model has columns added later, e.g. 0011's).
            at_0008 = sa_table(
                "estimations",
                *(sa_column(n) for n in ("id", "owner_id", "measurement_id", "payload")),
                sa_column("vehicle_snapshot", JSON),
                *(sa_column(n) for n in ("smoother", "time_varying", "created_at")),
                *(sa_column(n) for n in ("accepted_at", "accepted_by", "region_id", "road_type")),
            )

            def est(measurement: Measurement, accepted: datetime | None) -> int:
                values = dict(
                    owner_id=user.id,
                    measurement_id=measurement.id,
                    vehicle_snapshot=DEFAULT_VEHICLE.to_dict(),
                    payload="0%",
                    smoother=False,
                    time_varying=False,
                    created_at=t0,
                    accepted_at=accepted,
                    accepted_by=user.id if accepted else None,
                    region_id=region.id if accepted else None,
                    road_type="city" if accepted else None,
                )
                insert = at_0008.insert().values(**values).returning(at_0008.c.id)
                return int(session.execute(insert).scalar_one())

            # m1: three accepted (the middle one accepted last), one not; m2: one accepted.
            ids = dict(
                a=est(m1, t0),
                b=est(m1, t0 + timedelta(hours=2)),
                c=est(m1, t0 + timedelta(hours=1)),
                d=est(m1, None),
                e=est(m2, t0),
            )
            session.commit()
        upgrade(settings, "0009")
        with Session(engine) as session:
            query = select(Estimation.id).where(Estimation.accepted_at.is_not(None))
            assert set(session.scalars(query)) == {ids["b"], ids["e"]}
            entries = session.scalars(
                select(AuditEntry).where(AuditEntry.action == "estimation.unaccept")
            ).all()
            assert sorted((x.object_id, x.detail["replaced_by"]) for x in entries) == sorted(
                [(ids["a"], ids["b"]), (ids["c"], ids["b"])]
            )
            assert all(x.actor_id is None for x in entries)
        names = {ix["name"] for ix in inspect(engine).get_indexes("estimations")}
        assert ACCEPTED_PER_MEASUREMENT_INDEX in names
        downgrade(settings, "0008")
        names = {ix["name"] for ix in inspect(engine).get_indexes("estimations")}
        assert ACCEPTED_PER_MEASUREMENT_INDEX not in names
    finally:
        engine.dispose()


def test_0008_adds_the_session_epoch_and_the_event_stream_leases(
    fresh_db: Callable[[], Settings],
) -> None:
    settings = fresh_db()
    upgrade(settings, "0007")
    engine = create_db_engine(settings)
    try:
        with engine.begin() as conn:
            conn.execute(
                text(
                    "INSERT INTO users (id, username, password_hash, role, disabled, created_at)"
                    " VALUES (1, 'kept', 'x', 'engineer', false, CURRENT_TIMESTAMP)"
                )
            )
            conn.execute(
                text(
                    "INSERT INTO api_keys (id, owner_id, name, key_hash, prefix, scope, created_at)"
                    " VALUES (1, 1, 'k', 'h', 'rl_', 'read', CURRENT_TIMESTAMP)"
                )
            )
        upgrade(settings, "0008")
        with engine.connect() as conn:
            # Existing users start at epoch 0, the epoch of the tokens signed before.
            assert conn.execute(text("SELECT session_epoch FROM users")).scalar_one() == 0
        assert "event_streams" in _tables(settings)
        indexes = {ix["name"] for ix in inspect(engine).get_indexes("event_streams")}
        assert indexes == {"ix_event_streams_user_id"}
        downgrade(settings, "0007")
        engine.dispose()
        columns = {c["name"] for c in inspect(engine).get_columns("users")}
        assert "session_epoch" not in columns and "event_streams" not in _tables(settings)
        with engine.connect() as conn:
            # The column was dropped in place: the users table was not copied, so nothing
            # referring to a user cascaded away (SQLite runs with foreign keys on).
            assert conn.execute(text("SELECT count(*) FROM api_keys")).scalar_one() == 1
    finally:
        engine.dispose()
    assert current_revision(settings) == "0007"


def test_0011_adds_estimation_calibrate_false_for_the_stored_ones(
    fresh_db: Callable[[], Settings],
) -> None:
    # Estimations stored before 0011 ran with the nominal vehicle: they read calibrate false.
    settings = fresh_db()
    upgrade(settings, "0010")
    engine = create_db_engine(settings)
    try:
        with engine.begin() as conn:
            conn.execute(
                text(
                    "INSERT INTO users (id, username, password_hash, role, disabled, created_at,"
                    " session_epoch) VALUES (1, 'kept', 'x', 'engineer', false,"
                    " CURRENT_TIMESTAMP, 0)"
                )
            )
            conn.execute(
                text(
                    "INSERT INTO estimations (id, owner_id, vehicle_snapshot, payload, smoother,"
                    " time_varying, created_at) VALUES (1, 1, '{}', '0%', false, false,"
                    " CURRENT_TIMESTAMP)"
                )
            )
        upgrade(settings, "0011")
        engine.dispose()
        with engine.connect() as conn:
            assert conn.execute(text("SELECT calibrate FROM estimations")).scalar_one() in (
                False,
                0,
            )
        downgrade(settings, "0010")
        engine.dispose()
        columns = {c["name"] for c in inspect(engine).get_columns("estimations")}
        assert "calibrate" not in columns
        with engine.connect() as conn:
            # Dropped in place: the row is still there.
            assert conn.execute(text("SELECT count(*) FROM estimations")).scalar_one() == 1
    finally:
        engine.dispose()
    assert current_revision(settings) == "0010"
