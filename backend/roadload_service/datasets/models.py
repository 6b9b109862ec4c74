"""Tables of regions, dataset versions and their per-road-type and per-situation rows.

A dataset version is immutable: once written, campaigns refer to it and must always be able to
report the exact inputs they ran with. A change is a new version with an author and a reason.
The guard is twofold: ORM events refuse updates and deletes (a clear Python error), and database
triggers refuse them from any client (installed by the migration and by ``create_all``).
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import (
    CheckConstraint,
    ForeignKey,
    Index,
    String,
    Text,
    UniqueConstraint,
    event,
    inspect,
)
from sqlalchemy.engine import Connection
from sqlalchemy.orm import Mapped, Mapper, mapped_column, relationship

from roadload import PAYLOADS, ROAD_TYPES
from roadload_service.auth.models import username_of
from roadload_service.db import Base, IdPrimaryKey, one_of, utcnow


class DatasetImmutableError(RuntimeError):
    """An attempt to change or delete a stored dataset version."""


class Region(IdPrimaryKey, Base):
    """A market region, e.g. ``"A"``; its data lives in numbered versions."""

    __tablename__ = "regions"

    name: Mapped[str] = mapped_column(String(64), unique=True)
    description: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    versions: Mapped[list[DatasetVersion]] = relationship(
        order_by="DatasetVersion.number", viewonly=True
    )


class DatasetVersion(IdPrimaryKey, Base):
    """Version ``number`` of a region's dataset (1, 2, ... per region), never changed.

    The survey's individual answers (respondents × 15 shares) are an array, so they live in an
    ``.npz`` file under the data directory (`survey_path`, relative to it), checked by its
    SHA-256 when loaded; the scalar tables are rows, so they are float64 columns the database
    can constrain and query.
    """

    __tablename__ = "dataset_versions"
    __table_args__ = (
        UniqueConstraint("region_id", "number"),
        CheckConstraint("number >= 1", name="number_positive"),
        CheckConstraint("surveyed_customers >= 1", name="surveyed_positive"),
        Index(None, "created_at"),
    )

    region_id: Mapped[int] = mapped_column(ForeignKey("regions.id", ondelete="RESTRICT"))
    number: Mapped[int]
    parent_id: Mapped[int | None] = mapped_column(
        ForeignKey("dataset_versions.id", ondelete="RESTRICT")
    )
    # Nullable: the seed writes version 1 before anyone signed in. Users are disabled, not
    # deleted, so a version keeps its author.
    author_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="RESTRICT"))
    author_name: Mapped[str | None] = username_of(author_id)
    reason: Mapped[str] = mapped_column(Text)
    source: Mapped[str] = mapped_column(Text, default="")
    surveyed_customers: Mapped[int]
    survey_path: Mapped[str | None] = mapped_column(String(512))
    survey_sha256: Mapped[str | None] = mapped_column(String(64))
    survey_respondents: Mapped[int | None]
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    region: Mapped[Region] = relationship()
    # passive_deletes="all": never null the children's keys when a version is deleted (the
    # delete itself is refused, and it should be refused as a delete).
    road_stats: Mapped[list[RoadTypeStatsRow]] = relationship(
        order_by="RoadTypeStatsRow.id", cascade="save-update, merge", passive_deletes="all"
    )
    usage: Mapped[list[UsageRow]] = relationship(
        order_by="UsageRow.id", cascade="save-update, merge", passive_deletes="all"
    )


class RoadTypeStatsRow(IdPrimaryKey, Base):
    """Road statistics of one road type in one dataset version (units of reference_campaign)."""

    __tablename__ = "dataset_road_stats"
    __table_args__ = (
        UniqueConstraint("version_id", "road_type"),
        CheckConstraint(one_of("road_type", ROAD_TYPES), name="road_type"),
    )

    version_id: Mapped[int] = mapped_column(ForeignKey("dataset_versions.id", ondelete="RESTRICT"))
    road_type: Mapped[str] = mapped_column(String(16))
    s0_mean_m3: Mapped[float]
    s0_std_m3: Mapped[float]
    theta_mean: Mapped[float]
    theta_std: Mapped[float]
    speed_mean_kmh: Mapped[float]
    speed_std_kmh: Mapped[float]


class UsageRow(IdPrimaryKey, Base):
    """Mean share of mileage of one situation (road type × payload) in one version, percent."""

    __tablename__ = "dataset_usage"
    __table_args__ = (
        UniqueConstraint("version_id", "road_type", "payload"),
        CheckConstraint(one_of("road_type", ROAD_TYPES), name="road_type"),
        CheckConstraint(one_of("payload", PAYLOADS), name="payload"),
    )

    version_id: Mapped[int] = mapped_column(ForeignKey("dataset_versions.id", ondelete="RESTRICT"))
    road_type: Mapped[str] = mapped_column(String(16))
    payload: Mapped[str] = mapped_column(String(8))
    percent: Mapped[float]


IMMUTABLE_TABLES = ("dataset_versions", "dataset_road_stats", "dataset_usage")
"""Tables whose rows are written once and never updated or deleted."""


def _refuse_update(mapper: Mapper[object], connection: Connection, target: object) -> None:
    # SQLAlchemy calls this for every object flagged dirty, even without a net change (e.g. after
    # touching a relationship); only a changed column is a change of history.
    state = inspect(target)
    changed = [
        attr.key for attr in mapper.column_attrs if state.attrs[attr.key].history.has_changes()
    ]
    if changed:
        raise DatasetImmutableError(
            f"{type(target).__name__} is immutable (tried to change {', '.join(changed)}): "
            "create a new dataset version instead"
        )


def _refuse_delete(mapper: Mapper[object], connection: Connection, target: object) -> None:
    raise DatasetImmutableError(
        f"{type(target).__name__} is immutable and cannot be deleted: dataset history is kept"
    )


for _model in (DatasetVersion, RoadTypeStatsRow, UsageRow):
    event.listen(_model, "before_update", _refuse_update)
    event.listen(_model, "before_delete", _refuse_delete)


def immutable_guard_ddl(dialect: str) -> list[str]:
    """Return the SQL creating the database-level guard of the immutable tables.

    Parameters
    ----------
    dialect : str
        ``"sqlite"`` or ``"postgresql"``; other databases get no guard (empty list).

    Returns
    -------
    list of str
        Statements to execute in order, after the tables exist.
    """
    if dialect == "sqlite":
        return [
            f"CREATE TRIGGER {table}_no_{action.lower()} BEFORE {action} ON {table} "
            f"BEGIN SELECT RAISE(ABORT, '{table} rows are immutable'); END"
            for table in IMMUTABLE_TABLES
            for action in ("UPDATE", "DELETE")
        ]
    if dialect == "postgresql":
        # restrict_violation (SQLSTATE 23001) surfaces as an IntegrityError, like a constraint.
        statements = [
            # No '%' placeholder in the message: drivers with "pyformat" parameters would
            # read it as one.
            "CREATE OR REPLACE FUNCTION roadload_refuse_change() RETURNS trigger "
            "LANGUAGE plpgsql AS $$ BEGIN RAISE EXCEPTION USING "
            "MESSAGE = TG_TABLE_NAME || ' rows are immutable', ERRCODE = 'restrict_violation'; "
            "END $$"
        ]
        statements += [
            f"CREATE TRIGGER {table}_immutable BEFORE UPDATE OR DELETE ON {table} "
            "FOR EACH ROW EXECUTE FUNCTION roadload_refuse_change()"
            for table in IMMUTABLE_TABLES
        ]
        return statements
    return []


def _install_guard(target: object, connection: Connection, **kw: Any) -> None:
    for statement in immutable_guard_ddl(connection.dialect.name):
        connection.exec_driver_sql(statement)


# ``metadata.create_all`` (tests, quick starts) gets the same guard as a migrated database; on
# the metadata, not a table, because the triggers need all three tables to exist.
event.listen(Base.metadata, "after_create", _install_guard)
