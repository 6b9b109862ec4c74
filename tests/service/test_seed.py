from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pydantic import SecretStr
from sqlalchemy import Row, func, select
from sqlalchemy.orm import Session

from roadload import DEFAULT_VEHICLE, reference_region
from roadload_service.auth.models import Role, User
from roadload_service.datasets.models import DatasetVersion, Region, RoadTypeStatsRow, UsageRow
from roadload_service.datasets.service import get_version, load_version
from roadload_service.db import create_db_engine, session_factory
from roadload_service.migrations import upgrade
from roadload_service.models import Base
from roadload_service.security import verify_password
from roadload_service.seed import ADMIN_USERNAME, SeedReport, seed
from roadload_service.settings import Settings
from roadload_service.vehicles.models import Vehicle

SEEDED = (User, Region, DatasetVersion, RoadTypeStatsRow, UsageRow, Vehicle)


def _snapshot(session: Session) -> dict[str, list[Row[Any]]]:
    # Every column of every seeded table, so "same rows" means same content, not same count.
    out: dict[str, list[Row[Any]]] = {}
    for model in SEEDED:
        table = Base.metadata.tables[model.__tablename__]
        out[table.name] = list(session.execute(select(table).order_by(table.c.id)).all())
    return out


def _settings(migrated: Settings, tmp_path: Path, password: str | None) -> Settings:
    return migrated.model_copy(
        update={
            "data_dir": tmp_path,
            "admin_password": None if password is None else SecretStr(password),
        }
    )


def test_seed_creates_reference_data_once(
    session: Session, migrated_settings: Settings, tmp_path: Path
) -> None:
    settings = _settings(migrated_settings, tmp_path, "hunter2")
    first = seed(session, settings)
    assert first == SeedReport(
        regions=["A", "B"],
        dataset_versions=["A v1", "B v1"],
        vehicle_created=True,
        admin_created=True,
        admin_password=None,
    )
    rows = _snapshot(session)
    second = seed(session, settings)
    assert second == SeedReport()
    assert _snapshot(session) == rows

    for name in ("A", "B"):
        version = get_version(session, name)
        assert version.number == 1 and version.author_id is None
        assert load_version(version, tmp_path).to_dict() == reference_region(name).to_dict()
    vehicle = session.scalars(select(Vehicle).where(Vehicle.owner_id.is_(None))).one()
    assert vehicle.to_core() == DEFAULT_VEHICLE
    admin = session.scalars(select(User).where(User.username == ADMIN_USERNAME)).one()
    assert admin.role == Role.ADMIN.value and not admin.disabled
    assert verify_password(admin.password_hash, "hunter2")


def test_generated_admin_password(
    session: Session, migrated_settings: Settings, tmp_path: Path
) -> None:
    report = seed(session, _settings(migrated_settings, tmp_path, None))
    assert report.admin_created and report.admin_password is not None
    assert len(report.admin_password) >= 16
    admin = session.scalars(select(User).where(User.username == ADMIN_USERNAME)).one()
    assert verify_password(admin.password_hash, report.admin_password)
    # shown once: a second run neither regenerates nor returns it
    assert seed(session, _settings(migrated_settings, tmp_path, None)).admin_password is None
    assert verify_password(admin.password_hash, report.admin_password)


# PostgreSQL only: several API processes may start at once there. The embedded server seeds
# once, in its own process, before it starts workers.
@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)
def test_concurrent_seeds(backend: str, fresh_db: Callable[[], Settings]) -> None:
    settings = fresh_db().model_copy(update={"admin_password": SecretStr("pw")})
    upgrade(settings)
    engine = create_db_engine(settings)
    make_session = session_factory(engine)
    barrier = threading.Barrier(4)
    reports: list[SeedReport] = []
    errors: list[BaseException] = []

    def run() -> None:
        try:
            with make_session() as session:
                barrier.wait()
                reports.append(seed(session, settings))
        except BaseException as exc:  # reported by the main thread
            errors.append(exc)

    threads = [threading.Thread(target=run) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    try:
        assert errors == []
        assert sorted(r.admin_created for r in reports) == [False, False, False, True]
        assert sorted(v for r in reports for v in r.dataset_versions) == ["A v1", "B v1"]
        with make_session() as session:
            counts = {
                m.__tablename__: session.scalar(select(func.count()).select_from(m)) for m in SEEDED
            }
        assert counts == {
            "users": 1,
            "regions": 2,
            "dataset_versions": 2,
            "dataset_road_stats": 10,
            "dataset_usage": 30,
            "vehicles": 1,
        }
    finally:
        engine.dispose()
