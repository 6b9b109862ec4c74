"""Files the service creates are 0600 and its directories 0700, whatever the umask (issue 10).

``roadload.db`` holds password and API-key hashes; uploads are the users' recordings. The
service commands set the umask 0o077 (tests/cli covers a real ``roadload serve``); these tests
run under a permissive umask to show the explicit modes hold without it.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi import FastAPI
from sqlalchemy import text

from roadload_service.db import create_db_engine
from roadload_service.filemodes import create_private, open_private, private_dir, tighten
from roadload_service.measurements.models import Measurement
from roadload_service.settings import Settings
from tests.service.api import conftest as api
from tests.service.api.conftest import Actor, StrictClient
from tests.service.estimations.conftest import upload

# The API tests' fixtures (their own database, the app on it, users), as tests/service/estimations.
migrated_settings = api.migrated_settings
engine = api.engine
app = api.app
settings = api.settings
client = api.client
engineer = api.engineer


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture
def permissive_umask() -> Iterator[None]:
    previous = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(previous)


def test_the_sqlite_database_and_its_directory_are_private(
    tmp_path: Path, permissive_umask: None
) -> None:
    shared = tmp_path / "shared"
    shared.mkdir(mode=0o755)
    data = shared / "a" / "data"
    engine = create_db_engine(Settings(data_dir=data))
    try:
        with engine.begin() as conn:
            conn.execute(text("CREATE TABLE t (x INTEGER)"))
            conn.execute(text("INSERT INTO t VALUES (1)"))
        db = data / "roadload.db"
        assert _mode(db) == 0o600
        assert _mode(data) == _mode(data.parent) == 0o700
        # SQLite gives its WAL and shared-memory files the database's mode.
        sidecars = [p for p in (data / "roadload.db-wal", data / "roadload.db-shm") if p.exists()]
        assert sidecars and all(_mode(p) == 0o600 for p in sidecars)
    finally:
        engine.dispose()
    assert _mode(shared) == 0o755  # an existing directory keeps its mode


def test_helpers_create_private_and_tighten_what_was_readable(
    tmp_path: Path, permissive_umask: None
) -> None:
    assert create_private(tmp_path / "f") and _mode(tmp_path / "f") == 0o600
    assert not create_private(tmp_path / "f")  # something is there: left alone
    with open_private(tmp_path / "g") as fh:
        fh.write(b"x")
    assert _mode(tmp_path / "g") == 0o600
    with pytest.raises(FileExistsError):
        open_private(tmp_path / "g")
    assert _mode(private_dir(tmp_path / "d" / "e")) == 0o700
    old = tmp_path / "old"
    old.mkdir(mode=0o755)
    for name in ("roadload.db", "roadload.db-wal", "broker.sqlite", "other.txt"):
        (old / name).write_bytes(b"")
        os.chmod(old / name, 0o644)
    tighten(old, ("roadload.db", "broker.sqlite"))
    assert _mode(old) == 0o700
    assert [_mode(old / n) for n in ("roadload.db", "roadload.db-wal", "broker.sqlite")] == [
        0o600
    ] * 3
    assert _mode(old / "other.txt") == 0o644  # not named: the directory's mode protects it


def test_an_upload_is_stored_private(
    app: FastAPI,
    client: StrictClient,
    engineer: Actor,
    settings: Settings,
    permissive_umask: None,
) -> None:
    content = b"t,a\ns,g\n" + b"".join(f"{k / 100},1\n".encode() for k in range(40))
    response = upload(client, engineer, content)
    assert response.status_code == 201, response.text
    with app.state.sessionmaker() as session:
        row = session.get(Measurement, response.json()["id"])
        assert row is not None
        stored = settings.data_dir / row.stored_path
    assert _mode(stored) == 0o600
