from __future__ import annotations

import threading
from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path

import pytest
from sqlalchemy import Engine, inspect, select, text
from sqlalchemy.exc import IntegrityError, OperationalError, StatementError
from sqlalchemy.orm import Session

from roadload_service.campaigns.models import CampaignChunk
from roadload_service.db import create_db_engine, read_only, session_factory
from roadload_service.jobs.models import Job, JobKind
from roadload_service.migrations import upgrade
from roadload_service.models import Base
from roadload_service.settings import Settings
from roadload_service.vehicles.models import Vehicle
from tests.service.factories import make_campaign

TINY = 1e-20
HUGE = 1.2345678901234567e20


def _vehicle(name: str, mass: float) -> Vehicle:
    return Vehicle(
        name=name,
        owner_id=None,
        sprung_mass_0_kg=mass,
        sprung_mass_50_kg=TINY,
        sprung_mass_100_kg=HUGE,
        unsprung_mass_kg=1.0 / 3.0,
        suspension_stiffness_n_per_m=1.0,
        suspension_damping_ns_per_m=1.0,
        tyre_stiffness_n_per_m=1.0,
    )


def test_floats_are_float64(session: Session) -> None:
    session.add(_vehicle("floats", 0.1 + 0.2))
    session.flush()
    session.expire_all()
    row = session.execute(
        select(
            Vehicle.sprung_mass_0_kg,
            Vehicle.sprung_mass_50_kg,
            Vehicle.sprung_mass_100_kg,
            Vehicle.unsprung_mass_kg,
        ).where(Vehicle.name == "floats")
    ).one()
    # exact equality: a float32 column would give 1.0000000180025095e-20 and so on
    assert tuple(row) == (0.1 + 0.2, TINY, HUGE, 1.0 / 3.0)


def test_float_columns_are_double_precision(engine: Engine) -> None:
    columns = inspect(engine).get_columns("dataset_road_stats")
    types = {c["name"]: str(c["type"]).upper() for c in columns}
    expected = "DOUBLE PRECISION" if engine.dialect.name == "postgresql" else "DOUBLE"
    assert types["s0_mean_m3"] == expected


def test_timestamps_are_aware_utc(session: Session) -> None:
    paris = timezone(timedelta(hours=1))
    job = Job(kind=JobKind.CAMPAIGN.value, heartbeat_at=datetime(2026, 1, 2, 13, 0, tzinfo=paris))
    session.add(job)
    session.flush()
    session.expire_all()
    created, heartbeat = session.execute(
        select(Job.created_at, Job.heartbeat_at).where(Job.id == job.id)
    ).one()
    assert created.tzinfo is not None and created.utcoffset() == timedelta(0)
    assert abs(datetime.now(UTC) - created) < timedelta(minutes=5)
    assert heartbeat == datetime(2026, 1, 2, 12, 0, tzinfo=UTC)
    assert heartbeat.utcoffset() == timedelta(0)


def test_naive_timestamps_are_refused(session: Session) -> None:
    session.add(Job(kind=JobKind.CAMPAIGN.value, heartbeat_at=datetime(2026, 1, 2, 12, 0)))
    with pytest.raises(StatementError, match="naive datetime"):
        session.flush()
    session.rollback()


def test_chunk_is_unique_per_campaign(session: Session, tmp_path: Path) -> None:
    campaign = make_campaign(session, tmp_path)

    def chunk() -> CampaignChunk:
        return CampaignChunk(
            campaign_id=campaign.id,
            chunk_index=0,
            first_customer=0,
            last_customer=9,
            result_path="chunks/0.npz",
        )

    session.add(chunk())
    session.flush()
    with pytest.raises(IntegrityError), session.begin_nested():
        session.add(chunk())
    # the transaction stays usable and holds exactly one row
    count = session.scalar(
        text("select count(*) from campaign_chunks where campaign_id = :c"), {"c": campaign.id}
    )
    assert count == 1


def test_sqlite_engine_uses_wal_busy_timeout_and_foreign_keys(tmp_path: Path) -> None:
    engine = create_db_engine(Settings(data_dir=tmp_path / "d", sqlite_busy_timeout_ms=1234))
    try:
        with engine.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 1234
            assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
    finally:
        engine.dispose()
    assert (tmp_path / "d" / "roadload.db").exists()


def _sqlite_triggers(settings: Settings) -> dict[str, str]:
    engine = create_db_engine(settings)
    try:
        with engine.connect() as conn:
            sql = "select name, sql from sqlite_master where type = 'trigger'"
            rows = conn.exec_driver_sql(sql)
            return {name: text_ for name, text_ in rows}
    finally:
        engine.dispose()


def test_create_all_installs_the_same_guard_as_the_migration(tmp_path: Path) -> None:
    created, migrated = Settings(data_dir=tmp_path / "c"), Settings(data_dir=tmp_path / "m")
    engine = create_db_engine(created)
    try:
        Base.metadata.create_all(engine)
    finally:
        engine.dispose()
    upgrade(migrated)
    triggers = _sqlite_triggers(created)
    assert len(triggers) == 6 and "dataset_versions_no_update" in triggers
    assert triggers == _sqlite_triggers(migrated)


# -- SQLite transactions: write lock at BEGIN, deferred for read-only sessions -----------------
def _sqlite_engine(tmp_path: Path) -> Engine:
    settings = Settings(
        data_dir=tmp_path,
        database_url=f"sqlite:///{tmp_path / 'lock.db'}",
        sqlite_busy_timeout_ms=20_000,
    )
    engine = create_db_engine(settings)
    with engine.begin() as conn:
        conn.exec_driver_sql("CREATE TABLE t (v INTEGER)")
    return engine


def _count(engine: Engine) -> int:
    with engine.connect() as conn:
        return int(conn.exec_driver_sql("SELECT count(*) FROM t").scalar_one())


def test_sqlite_read_then_write_survives_a_concurrent_writer(tmp_path: Path) -> None:
    # The pattern of POST /campaigns or a cancel: read, then write, while a worker commits.
    # With a deferred BEGIN the final write failed at once ("database is locked").
    engine = _sqlite_engine(tmp_path)
    factory = session_factory(engine)
    other_committed = threading.Event()

    def other_writer() -> None:
        with factory() as other:
            other.execute(text("INSERT INTO t VALUES (1)"))
            other.commit()
        other_committed.set()

    with factory() as session:
        assert session.execute(text("SELECT count(*) FROM t")).scalar_one() == 0
        thread = threading.Thread(target=other_writer)
        thread.start()
        # The other writer waits for this transaction's lock instead of committing under it
        # (it would need well under a millisecond otherwise).
        assert not other_committed.wait(0.5)
        session.execute(text("INSERT INTO t VALUES (2)"))
        session.commit()
    thread.join(20)
    assert other_committed.is_set()
    assert _count(engine) == 2
    engine.dispose()


def test_sqlite_read_only_session_neither_waits_for_nor_blocks_a_writer(tmp_path: Path) -> None:
    engine = _sqlite_engine(tmp_path)
    writer = session_factory(engine)
    reader = session_factory(read_only(engine))
    with reader() as r:
        assert r.execute(text("SELECT count(*) FROM t")).scalar_one() == 0
        with writer() as w:  # would wait 20 s (the busy timeout) if the reader held the lock
            w.execute(text("INSERT INTO t VALUES (1)"))
            w.commit()
        # Still its own snapshot (WAL): the reader sees the table as when it began.
        assert r.execute(text("SELECT count(*) FROM t")).scalar_one() == 0
        # Why a read-only session must commit before it writes: its stale snapshot cannot
        # start a write transaction, and SQLite says so at once.
        with pytest.raises(OperationalError, match="locked"):
            r.execute(text("INSERT INTO t VALUES (2)"))
        r.rollback()
        # A transaction that starts with its write is fine.
        r.execute(text("INSERT INTO t VALUES (2)"))
        r.commit()
    assert _count(engine) == 2
    engine.dispose()
