"""First-start data: the reference regions, the default vehicle and the bootstrap admin.

Idempotent and safe to run concurrently (two API processes starting at once on PostgreSQL):
every insert relies on a unique constraint inside a savepoint, and a conflict means "someone
else created it", so the existing row is used instead.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from roadload import DEFAULT_VEHICLE, reference_document
from roadload_service.auth.models import Role, User
from roadload_service.datasets.models import DatasetVersion, Region
from roadload_service.datasets.service import VersionConflictError, create_dataset_version
from roadload_service.db import Base
from roadload_service.security import generate_password, hash_password
from roadload_service.settings import Settings
from roadload_service.vehicles.models import Vehicle

ADMIN_USERNAME = "admin"
DEFAULT_VEHICLE_NAME = "default"

_Row = TypeVar("_Row", bound=Base)


@dataclass
class SeedReport:
    """What one seed run created (empty lists and None when everything already existed).

    Attributes
    ----------
    regions : list of str
        Regions created.
    dataset_versions : list of str
        Versions created, as ``"A v1"``.
    vehicle_created : bool
        Whether the default vehicle was created.
    admin_created : bool
        Whether the ``admin`` user was created.
    admin_password : str or None
        The generated admin password, to print once; None if the admin existed or the password
        came from ``ROADLOAD_ADMIN_PASSWORD``.
    """

    regions: list[str] = field(default_factory=list)
    dataset_versions: list[str] = field(default_factory=list)
    vehicle_created: bool = False
    admin_created: bool = False
    admin_password: str | None = None


def _get_or_insert(
    session: Session, find: Callable[[], _Row | None], make: Callable[[], _Row]
) -> tuple[_Row, bool]:
    existing = find()
    if existing is not None:
        return existing, False
    row = make()
    try:
        # A concurrent seeder's insert makes ours fail on the unique constraint (on PostgreSQL
        # after waiting for its commit); the savepoint keeps our transaction usable.
        with session.begin_nested():
            session.add(row)
    except IntegrityError:
        found = find()
        if found is None:
            raise
        return found, False
    return row, True


def seed(session: Session, settings: Settings) -> SeedReport:
    """Create whatever of the first-start data is missing, and commit.

    Parameters
    ----------
    session : sqlalchemy.orm.Session
        A session on a migrated database; committed on success.
    settings : Settings
        Supplies ``admin_password`` (a password is generated when it is unset) and the data
        directory.

    Returns
    -------
    SeedReport
        What was created by this call.

    Notes
    -----
    An existing admin is left alone: changing ``ROADLOAD_ADMIN_PASSWORD`` later does not reset a
    password someone may have changed since.
    """
    report = SeedReport()
    given = settings.admin_password.get_secret_value() if settings.admin_password else None
    password = given or generate_password()
    _, created = _get_or_insert(
        session,
        lambda: session.scalar(select(User).where(User.username == ADMIN_USERNAME)),
        lambda: User(
            username=ADMIN_USERNAME, password_hash=hash_password(password), role=Role.ADMIN.value
        ),
    )
    if created:
        report.admin_created = True
        report.admin_password = None if given else password

    _, created = _get_or_insert(
        session,
        lambda: session.scalar(
            select(Vehicle).where(Vehicle.owner_id.is_(None), Vehicle.name == DEFAULT_VEHICLE_NAME)
        ),
        lambda: Vehicle.from_core(DEFAULT_VEHICLE, name=DEFAULT_VEHICLE_NAME, owner_id=None),
    )
    report.vehicle_created = created

    doc = reference_document()
    for name, data in doc["regions"].items():

        def find_region(name: str = name) -> Region | None:
            return session.scalar(select(Region).where(Region.name == name))

        def make_region(name: str = name) -> Region:
            return Region(name=name, description=f"Region {name} of the paper's reference data")

        region, created = _get_or_insert(session, find_region, make_region)
        if created:
            report.regions.append(name)
        has_version = session.scalar(
            select(DatasetVersion.id).where(DatasetVersion.region_id == region.id).limit(1)
        )
        if has_version is not None:
            continue
        try:
            create_dataset_version(
                session,
                name,
                data,
                author_id=None,
                reason="reference data shipped with roadload",
                data_dir=settings.data_dir,
                source=str(doc["source"]),
            )
        except VersionConflictError:
            # Another seeder wrote version 1 of this region first: that is the same data.
            continue
        report.dataset_versions.append(f"{name} v1")
    session.commit()
    return report
