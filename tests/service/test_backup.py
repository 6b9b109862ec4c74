"""The online backup's order of database and files, on SQLite and PostgreSQL.

A row deleted between the database snapshot and the copy of the files (its file removed just
after, as `delete_measurement` does) must not end up in the archive without its file. The
race is made deterministic with the fault point between the two steps
(``backup.between_database_and_files``, `roadload_service.faults.hook`). Every kind of job file
going through backup and restore with real processes is in ``tests/e2e/test_ops_over_http.py``.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tarfile
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import create_engine, select, text
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session

from roadload_service.backup import SNAPSHOT_ROUNDS, BackupError, backup, file_columns
from roadload_service.db import create_db_engine
from roadload_service.faults import hook
from roadload_service.measurements.models import Measurement
from roadload_service.measurements.service import delete_measurement
from roadload_service.migrations import upgrade
from roadload_service.ops import create_user
from roadload_service.restore import restore
from roadload_service.settings import Settings

from .conftest import POSTGRES_URL, _require_postgres

POINT = "backup.between_database_and_files"


@pytest.fixture
def source_and_target(backend: str, tmp_path: Path) -> Iterator[tuple[Settings, Settings]]:
    """Settings of a migrated source deployment and of an empty target, on ``backend``.

    PostgreSQL: two databases of their own (a dump is of a whole database), dropped after.
    """
    if backend == "sqlite":
        yield (
            Settings(data_dir=tmp_path / "src"),
            Settings(data_dir=tmp_path / "dst"),
        )
        return
    _require_postgres()
    for tool in ("pg_dump", "pg_restore"):
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} is not installed")
    admin = create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT")
    names = [f"rl_bk_{uuid.uuid4().hex[:10]}_{x}" for x in ("src", "dst")]
    with admin.connect() as conn:
        for name in names:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
    base = make_url(POSTGRES_URL)
    try:
        yield tuple(  # type: ignore[misc]
            Settings(
                data_dir=tmp_path / side,
                database_url=base.set(database=name).render_as_string(hide_password=False),
            )
            for side, name in zip(("src", "dst"), names, strict=True)
        )
    finally:
        with admin.connect() as conn:
            for name in names:
                conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


def _measurement(session: Session, settings: Settings, owner_id: int, k: int) -> int:
    """Store an upload's file, then its row (the order the upload code keeps)."""
    content = os.urandom(2048)
    relative = f"measurements/{uuid.uuid4().hex}.csv"
    path = settings.data_dir / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(content)
    row = Measurement(
        owner_id=owner_id,
        original_filename=f"drive{k}.csv",
        stored_path=relative,
        sha256=hashlib.sha256(content).hexdigest(),
        size_bytes=len(content),
        format="csv",
    )
    session.add(row)
    session.commit()
    return row.id


def _prepare(settings: Settings, n: int) -> tuple[list[int], int]:
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    upgrade(settings)
    engine = create_db_engine(settings)
    with Session(engine, expire_on_commit=False) as session:
        owner = create_user(session, "pat", "engineer", "pat's password")
        ids = [_measurement(session, settings, owner.id, k) for k in range(n)]
    engine.dispose()
    return ids, owner.id


def _delete(settings: Settings, measurement_id: int, actor_id: int) -> None:
    engine = create_db_engine(settings)
    with Session(engine) as session:
        row = session.get(Measurement, measurement_id)
        assert row is not None
        delete_measurement(session, row, actor_id=actor_id, data_dir=settings.data_dir)
    engine.dispose()


def _rows_and_files(settings: Settings) -> dict[int, bytes]:
    """Each measurement row of ``settings``'s database, with its file's bytes (must exist)."""
    engine = create_db_engine(settings)
    with Session(engine) as session:
        rows = list(session.execute(select(Measurement.id, Measurement.stored_path)))
    engine.dispose()
    return {mid: (settings.data_dir / rel).read_bytes() for mid, rel in rows}


def test_a_row_deleted_between_database_and_files_is_not_archived_without_its_file(
    source_and_target: tuple[Settings, Settings], tmp_path: Path
) -> None:
    source, target = source_and_target
    (doomed, kept), owner = _prepare(source, 2)
    doomed_file = _rows_and_files(source)[doomed]
    rounds: list[int] = []

    def delete_once() -> None:
        rounds.append(len(rounds))
        if len(rounds) == 1:  # after the first snapshot: row gone, then its file
            _delete(source, doomed, owner)

    archive = tmp_path / "backup.tar.gz"
    with hook(POINT, delete_once):
        backup(source, archive)
    # The first snapshot named a file that was gone by the copy: a second one was taken.
    assert len(rounds) == 2
    with tarfile.open(archive) as tar:
        archived = {
            tar.extractfile(m).read()
            for m in tar.getmembers()
            if m.name.startswith("data/measurements/")
        }  # type: ignore[union-attr]
    assert doomed_file not in archived

    restore(target, archive)
    restored = _rows_and_files(target)  # every restored row's file exists
    assert set(restored) == {kept}
    assert restored[kept] == _rows_and_files(source)[kept]


def test_rows_losing_files_at_every_snapshot_fail_the_backup(
    source_and_target: tuple[Settings, Settings], tmp_path: Path
) -> None:
    source, _ = source_and_target
    ids, owner = _prepare(source, SNAPSHOT_ROUNDS + 1)
    victims = iter(ids)

    def delete_one() -> None:
        _delete(source, next(victims), owner)

    archive = tmp_path / "backup.tar.gz"
    with hook(POINT, delete_one), pytest.raises(BackupError, match="try again"):
        backup(source, archive)
    assert not archive.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left
    assert len(_rows_and_files(source)) == 1


def test_file_columns_name_every_kind_of_job_file() -> None:
    # Adding a kind of file means adding its column here (and to the e2e round trip).
    assert file_columns() == [
        ("campaign_chunks", "result_path"),
        ("campaigns", "result_path"),
        ("dataset_versions", "survey_path"),
        ("estimations", "profile_path"),
        ("measurements", "stored_path"),
        ("schedules", "result_path"),
        ("studies", "result_path"),
    ]
