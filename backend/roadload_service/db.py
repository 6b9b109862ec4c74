"""Database plumbing: the declarative base, column types, engine and session factories.

SQLite (the embedded default) and PostgreSQL via psycopg 3 (production) are supported. Floats are
always ``Double`` (float64 / DOUBLE PRECISION) and timestamps are timezone-aware UTC on both.
"""

from __future__ import annotations

import sqlite3
import time
from collections.abc import Callable, Iterable
from contextlib import AbstractContextManager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from sqlalchemy import (
    JSON,
    DateTime,
    Double,
    Engine,
    MetaData,
    create_engine,
    delete,
    event,
)
from sqlalchemy.engine import URL, Dialect, make_url
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, sessionmaker
from sqlalchemy.pool import ConnectionPoolEntry
from sqlalchemy.types import TypeDecorator

from roadload_service.filemodes import create_private, private_dir
from roadload_service.settings import Settings

# Deterministic constraint names: Alembic's SQLite batch mode recreates tables and must be able to
# name every constraint, and a migration written today must match the models tomorrow.
NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    """Return the current time as an aware UTC datetime."""
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """An aware-UTC timestamp on every backend.

    PostgreSQL stores ``timestamptz``; SQLite has no time-zone type, so values are converted to
    UTC before they are written and marked UTC when read. Naive datetimes are refused: guessing
    their zone is how timestamps silently shift by hours.
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        """Convert an aware datetime to UTC; refuse naive ones."""
        if value is None:
            return None
        if value.tzinfo is None or value.utcoffset() is None:
            raise ValueError(f"naive datetime {value!r}: timestamps must be timezone-aware")
        value = value.astimezone(UTC)
        # SQLite's DATETIME stores no offset; store the UTC wall time.
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        """Return an aware UTC datetime."""
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=UTC)
        return value.astimezone(UTC)


class Base(DeclarativeBase):
    """Declarative base of every table; floats are float64 and datetimes aware UTC."""

    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map: ClassVar[dict[Any, Any]] = {
        float: Double(),
        datetime: UTCDateTime(),
        dict[str, Any]: JSON(),
        list[Any]: JSON(),
    }


class IdPrimaryKey:
    """The integer surrogate key ``id`` most tables have, declared once; first column.

    ``sort_order=-1``: a mixin's columns otherwise follow the table's own.
    """

    id: Mapped[int] = mapped_column(primary_key=True, sort_order=-1)


def delete_older_than(session: Session, column: Any, cutoff: datetime) -> int:
    """Delete the rows of ``column``'s table whose ``column`` is before ``cutoff``; how many.

    The sweeper's purges (idempotency keys, rate buckets, revocations, stream leases) are
    this one bulk DELETE, without loading the rows; the caller commits.
    """
    result = session.execute(
        delete(column.table).where(column < cutoff).execution_options(synchronize_session=False)
    )
    return int(getattr(result, "rowcount", 0) or 0)


def one_of(column: str, values: Iterable[str]) -> str:
    """Return the SQL of a CHECK that ``column`` takes one of ``values``.

    Enumerations are short strings with a CHECK rather than native PostgreSQL enums, so adding a
    value later is a one-line migration on both databases.
    """
    return f"{column} IN ({', '.join(repr(str(v)) for v in values)})"


def _is_sqlite(url: URL) -> bool:
    return url.get_backend_name() == "sqlite"


def create_db_engine(settings: Settings, **kwargs: Any) -> Engine:
    """Create the engine of ``settings.database_url``.

    Parameters
    ----------
    settings : Settings
        Supplies the URL, the data directory (created for a SQLite file) and the busy timeout.
    **kwargs
        Passed to `sqlalchemy.create_engine` (e.g. ``poolclass``).

    Returns
    -------
    sqlalchemy.Engine
        For SQLite: WAL journal, busy timeout, foreign keys on, and transactions begun by
        SQLAlchemy (see Notes). For PostgreSQL: pre-ping so a restarted server is survived.

    Notes
    -----
    Python's ``sqlite3`` module begins transactions lazily and on its own terms, which breaks
    SAVEPOINTs and makes SELECTs run outside the transaction. Following SQLAlchemy's documented
    recipe, the driver's handling is switched off and SQLAlchemy emits ``BEGIN`` itself.

    On SQLite that ``BEGIN`` is ``BEGIN IMMEDIATE``: the transaction takes the write lock at
    once, waiting up to the busy timeout for it. A deferred transaction that reads and then
    writes cannot wait: if another connection committed after its read, SQLite refuses the
    write at once ("database is locked", SQLITE_BUSY_SNAPSHOT) and only a retry of the whole
    unit of work helps. Sessions that only read are bound to `read_only` engines, whose
    transactions stay deferred and so run beside a writer (WAL). Every transaction must then be
    short: one holding the write lock while it computes makes every other writer wait.
    """
    url = make_url(settings.database_url)
    in_memory = _is_sqlite(url) and (not url.database or url.database == ":memory:")
    if "poolclass" not in kwargs and not in_memory:
        # The queue pool of a file or server database: bounded, and quick to say it is
        # exhausted (the API turns its timeout into a 503).
        kwargs.setdefault("pool_size", settings.database_pool_size)
        kwargs.setdefault("max_overflow", settings.database_max_overflow)
        kwargs.setdefault("pool_timeout", settings.database_pool_timeout_s)
    if _is_sqlite(url):
        if not in_memory and url.database:
            # Private before SQLite opens it: it holds password and API-key hashes (its -wal
            # and -shm files get the database's mode).
            create_private(private_dir(Path(url.database).parent) / Path(url.database).name)
        engine = create_engine(url, **kwargs)
        timeout = int(settings.sqlite_busy_timeout_ms)

        @event.listens_for(engine, "connect")
        def _sqlite_connect(dbapi_conn: sqlite3.Connection, _: ConnectionPoolEntry) -> None:
            dbapi_conn.isolation_level = None
            cursor = dbapi_conn.cursor()
            # WAL lets readers (the dashboard) proceed while a worker writes; the busy timeout
            # makes concurrent writers wait for the lock instead of failing at once.
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute(f"PRAGMA busy_timeout={timeout}")
            # SQLite ignores foreign keys unless asked, per connection.
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.close()

        @event.listens_for(engine, "begin")
        def _sqlite_begin(conn: Any) -> None:
            deferred = conn.get_execution_options().get(READ_ONLY_OPTION, False)
            conn.exec_driver_sql("BEGIN" if deferred else "BEGIN IMMEDIATE")

        return engine
    kwargs.setdefault("pool_pre_ping", True)
    return create_engine(url, **kwargs)


READ_ONLY_OPTION = "roadload_read_only"
"""Execution option of `read_only` engines: on SQLite their transactions begin deferred."""


def read_only(engine: Engine) -> Engine:
    """Return ``engine`` (same pool) for sessions that only read.

    On SQLite their transactions begin deferred, so they neither wait for nor block a writer.
    A write in such a session must be the first statement of its transaction (commit first):
    then SQLite waits for the lock as usual. On PostgreSQL nothing changes.
    """
    return engine.execution_options(**{READ_ONLY_OPTION: True})


def session_factory(engine: Engine) -> sessionmaker[Session]:
    """Return a session factory bound to ``engine``.

    ``expire_on_commit=False`` so objects returned by a service stay readable after its commit.
    """
    return sessionmaker(bind=engine, expire_on_commit=False)


_T = TypeVar("_T")


def run_transaction(
    factory: Callable[[], AbstractContextManager[Session]],
    work: Callable[[Session], _T],
    *,
    tries: int = 30,
) -> _T:
    """Run ``work`` in a new session and commit, retrying the whole unit when the database is busy.

    For the workers' short units of work. A busy SQLite database (past its busy timeout) or a
    PostgreSQL deadlock is transient: the unit runs again, with a backoff of at most 0.5 s.
    ``factory`` is a sessionmaker, or ``lambda: contextlib.nullcontext(session)`` to run the
    unit in a request's own session (rolled back, not closed, between tries).
    """
    for attempt in range(tries):
        with factory() as session:
            try:
                value = work(session)
                session.commit()
                return value
            except OperationalError:
                session.rollback()
                if attempt == tries - 1:
                    raise
        time.sleep(min(0.5, 0.02 * 2**attempt))
    raise AssertionError("unreachable")
