"""Backup and restore of a deployment (``roadload backup``, ``roadload restore``).

A backup is one ``.tar.gz`` holding the application database and the data directory, with a
``manifest.json`` (format, version, checksums) that `restore` verifies before it touches
anything.

Archive layout::

    manifest.json                      what follows, with the SHA-256 and size of every file
    database/roadload.sqlite3          SQLite: a consistent copy (sqlite3 backup API)
    database/roadload.pgdump           PostgreSQL: ``pg_dump --format=custom``
    data/<relative path>               every file of the data directory except the ones below

Left out of the data directory: the SQLite application database and its WAL/SHM files (they are
in ``database/``), the embedded broker's file (queued messages are transient: the reaper
re-sends work whose job rows say it is unfinished; a restore empties it), numba's cache (rebuilt
on demand), the workers' metric files (``metrics/``), the lock of a running server and the
staging directories of a restore in progress.

The files the jobs and uploads write are named by rows, relative to the data directory, in
every ``*_path`` text column of the schema (`file_columns`): uploads
(``measurements.stored_path``), survey arrays of dataset versions (``surveys/``), campaign
chunks and results (``campaigns/<id>/chunks/*.npz``, ``campaigns/<id>/result.json``),
estimated profiles (``estimations/<id>.npz``) and studies (``studies/<id>/study.json``, named;
its variants' chunks and results beside it go along as other files do). The signing key
(``secret_key``) and any other file go along as they are.

Consistency: `backup` takes the database snapshot first and reads, from that same snapshot,
every file its rows name; then it copies exactly those files. A file that is gone by then
belongs to a row deleted after the snapshot (files are removed only after their row), so the
snapshot is taken again, up to `SNAPSHOT_ROUNDS` times: an archive never holds a row without
its file. Files written after the snapshot (their rows are committed after them) are harmless
extras, as are files no row names.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sqlite3
import subprocess
import tarfile
import tempfile
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path, PurePosixPath
from typing import Any

from sqlalchemy import String, text
from sqlalchemy.engine import URL, Connection, make_url

from roadload_service.db import Base, create_db_engine
from roadload_service.faults import crash_point
from roadload_service.ops import SERVE_LOCK_NAME, OpsError
from roadload_service.settings import Settings

BACKUP_FORMAT = "roadload-backup"
BACKUP_VERSION = 1
"""Version of the archive layout; `restore` refuses any other."""

MANIFEST_NAME = "manifest.json"
SQLITE_MEMBER = "database/roadload.sqlite3"
PGDUMP_MEMBER = "database/roadload.pgdump"
DATA_PREFIX = "data/"
NUMBA_CACHE_DIRNAME = "numba-cache"
"""Directory of numba's on-disk kernel cache inside the data directory (not backed up)."""
METRICS_DIRNAME = "metrics"
"""Directory of the workers' metric files under ``roadload serve`` (not backed up)."""
SNAPSHOT_ROUNDS = 5
"""Database snapshots `backup` takes at most while rows keep losing their files under it."""

RESTORE_STAGING_PREFIX = ".roadload-restore-"
BACKUP_STAGING_PREFIX = ".roadload-backup-"
_SQLITE_SIDECARS = ("-wal", "-shm", "-journal")
_CHUNK = 1024 * 1024
_PG_TIMEOUT_S = 3600.0  # a dump of a large database takes minutes, not hours


class BackupError(OpsError):
    """A backup could not be written, or an archive is not a valid roadload backup."""


# -- helpers ----------------------------------------------------------------------------------
def _sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        while chunk := fh.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def _sqlite_path(url: URL) -> Path | None:
    """Return the file of a SQLite URL, None for another backend; refuse in-memory databases."""
    if url.get_backend_name() != "sqlite":
        return None
    if not url.database or url.database == ":memory:":
        raise BackupError("an in-memory SQLite database cannot be backed up or restored")
    return Path(url.database).expanduser().resolve()


def _backend(url: URL) -> str:
    name = url.get_backend_name()
    if name not in ("sqlite", "postgresql"):
        raise BackupError(f"backup supports SQLite and PostgreSQL databases, not {name}")
    return name


def _sqlite_files(raw_url: str) -> list[Path]:
    """Return the files (database, WAL, SHM, journal) of a SQLite URL; [] for other URLs."""
    try:
        url = make_url(raw_url)
    except Exception:  # not a SQLAlchemy URL: names no file of ours
        return []
    if url.get_backend_name() != "sqlite" or not url.database or url.database == ":memory:":
        return []
    path = Path(url.database).expanduser().resolve()
    return [path, *(path.with_name(path.name + s) for s in _SQLITE_SIDECARS)]


def _embedded_broker_files(settings: Settings) -> list[Path]:
    if not settings.broker_url.startswith("sqla+"):
        return []
    return _sqlite_files(settings.broker_url.removeprefix("sqla+"))


def _excluded_paths(settings: Settings) -> set[Path]:
    """Absolute paths of the data directory's files that are not part of its backed-up content."""
    return {*_sqlite_files(settings.database_url), *_embedded_broker_files(settings)}


def _data_files(settings: Settings, also_exclude: set[Path] | None = None) -> Iterator[Path]:
    """Yield the data directory's files to back up, as paths relative to it, sorted."""
    root = settings.data_dir
    if not root.is_dir():
        return
    excluded = _excluded_paths(settings) | (also_exclude or set()) | {root / SERVE_LOCK_NAME}
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        # Pruned in place, so os.walk does not descend into them.
        dirnames[:] = sorted(
            d
            for d in dirnames
            if not (here == root and d in (NUMBA_CACHE_DIRNAME, METRICS_DIRNAME))
            and not d.startswith((RESTORE_STAGING_PREFIX, BACKUP_STAGING_PREFIX))
            and not (here / d).is_symlink()
        )
        for name in sorted(filenames):
            path = here / name
            if path in excluded or path.is_symlink() or not path.is_file():
                continue
            yield path.relative_to(root)


def _pg_env_and_dsn(url: URL) -> tuple[dict[str, str], str]:
    """Return the environment and libpq connection URI of a SQLAlchemy PostgreSQL URL.

    The password travels in ``PGPASSWORD``, never on the command line (where ``ps`` shows it).
    """
    env = dict(os.environ)
    if url.password is not None:
        env["PGPASSWORD"] = str(url.password)
    dsn = url.set(drivername="postgresql", password=None).render_as_string(hide_password=False)
    return env, dsn


def _pg_tool(name: str) -> str:
    found = shutil.which(name)
    if found is None:
        raise BackupError(
            f"{name} is not on PATH: install the PostgreSQL client tools to back up or restore "
            "a PostgreSQL database"
        )
    return found


def _run_pg(argv: list[str], env: dict[str, str], what: str) -> None:
    try:
        done = subprocess.run(
            argv, env=env, capture_output=True, text=True, timeout=_PG_TIMEOUT_S, check=False
        )
    except subprocess.TimeoutExpired:
        raise BackupError(f"{what} did not finish within {_PG_TIMEOUT_S:g} s") from None
    if done.returncode != 0:
        lines = [ln for ln in done.stderr.strip().splitlines() if ln.strip()]
        reason = lines[0] if lines else f"exit code {done.returncode}"
        raise BackupError(f"{what} failed: {reason}")


def _alembic_revision(settings: Settings) -> str | None:
    from roadload_service.migrations import current_revision

    try:
        return current_revision(settings)
    except Exception:  # an unreachable or unmigrated database simply has no revision
        return None


# -- backup -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class BackupReport:
    """What `backup` wrote.

    Attributes
    ----------
    path : pathlib.Path
        The archive.
    backend : str
        ``sqlite`` or ``postgresql``.
    revision : str or None
        The database's Alembic revision.
    data_files : int
        Files of the data directory in the archive.
    size_bytes : int
        Size of the archive.
    """

    path: Path
    backend: str
    revision: str | None
    data_files: int
    size_bytes: int


def _sqlite_copy(source: Path, target: Path, busy_timeout_ms: int) -> None:
    """Copy a live SQLite database consistently with the sqlite3 online-backup API.

    The backup API reads a snapshot that includes pages still in the WAL, and retries when a
    writer changes the database mid-copy, so this is safe while the server runs; copying the
    file with ``cp`` is not (it misses the WAL and can catch a half-written page).
    """
    # Read-write mode although it only reads: a read-only connection cannot open a WAL database
    # whose -shm file is absent (the state after the server's last connection closed).
    src = sqlite3.connect(source, timeout=busy_timeout_ms / 1000)
    try:
        dst = sqlite3.connect(target)
        try:
            src.backup(dst)
            # A self-contained file: no WAL beside it in the archive. The server switches the
            # restored database back to WAL on its first connection.
            dst.execute("PRAGMA journal_mode=DELETE")
            dst.commit()
        finally:
            dst.close()
    finally:
        src.close()


def file_columns() -> list[tuple[str, str]]:
    """Return the (table, column) pairs whose values name files under the data directory.

    Every text column called ``*_path`` of the schema: a new kind of job file is covered by
    naming its column so.
    """
    import roadload_service.models  # noqa: F401  (every table, so the metadata is complete)

    return sorted(
        (table.name, column.name)
        for table in Base.metadata.tables.values()
        for column in table.columns
        if column.name.endswith("_path") and isinstance(column.type, String)
    )


def _data_relative(value: object) -> str | None:
    """Return ``value`` as a path relative to the data directory, None if it is not one."""
    if not isinstance(value, str) or not value:
        return None
    path = PurePosixPath(value)
    if path.is_absolute() or ".." in path.parts or "\\" in value:
        return None
    return path.as_posix()


def _sqlite_named_files(copy: Path) -> set[str]:
    """Return the data files the rows of the SQLite database ``copy`` name."""
    named: set[str] = set()
    conn = sqlite3.connect(copy)
    try:
        for table, column in file_columns():
            present = {row[1] for row in conn.execute(f'PRAGMA table_info("{table}")')}
            if column not in present:
                continue  # an older schema, without this kind of file
            for (value,) in conn.execute(f'SELECT "{column}" FROM "{table}"'):
                rel = _data_relative(value)
                if rel is not None:
                    named.add(rel)
    finally:
        conn.close()
    return named


def _pg_named_files(conn: Connection) -> set[str]:
    """Return the data files named by the rows ``conn``'s transaction sees."""
    present = {
        (str(t), str(c))
        for t, c in conn.execute(
            text(
                "SELECT table_name, column_name FROM information_schema.columns "
                "WHERE table_schema = current_schema()"
            )
        )
    }
    named: set[str] = set()
    for table, column in file_columns():
        if (table, column) not in present:
            continue
        for (value,) in conn.execute(text(f'SELECT "{column}" FROM "{table}"')):
            rel = _data_relative(value)
            if rel is not None:
                named.add(rel)
    return named


def _snapshot_database(settings: Settings, url: URL, target: Path) -> set[str]:
    """Write the database's snapshot to ``target``; return the data files its rows name."""
    sqlite_db = _sqlite_path(url)
    if sqlite_db is not None:
        try:
            _sqlite_copy(sqlite_db, target, settings.sqlite_busy_timeout_ms)
        except sqlite3.Error as exc:
            raise BackupError(f"could not copy the database {sqlite_db}: {exc}") from None
        # The copy is the snapshot: its rows are exactly the ones archived.
        return _sqlite_named_files(target)
    env, dsn = _pg_env_and_dsn(url)
    pg_dump = _pg_tool("pg_dump")
    engine = create_db_engine(settings)
    try:
        with engine.connect() as conn:
            conn = conn.execution_options(isolation_level="REPEATABLE READ")
            with conn.begin():
                # The file names and pg_dump read one snapshot: this transaction exports it
                # and stays open until the dump is done (PostgreSQL's synchronized snapshots).
                snapshot = str(conn.execute(text("SELECT pg_export_snapshot()")).scalar_one())
                named = _pg_named_files(conn)
                _run_pg(
                    [pg_dump, "--format=custom", f"--snapshot={snapshot}", f"--file={target}", dsn],
                    env,
                    "pg_dump",
                )
    except OpsError:
        raise
    except Exception as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BackupError(f"could not read the database: {reason}") from None
    finally:
        engine.dispose()
    return named


def _stage(source: Path, target: Path) -> bool:
    """Copy ``source`` to ``target``; False if ``source`` no longer exists."""
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        shutil.copy2(source, target)
    except FileNotFoundError:
        return False
    return True


def backup(settings: Settings, out: Path) -> BackupReport:
    """Write a backup of the database and data directory of ``settings`` to ``out``.

    Parameters
    ----------
    settings : Settings
        Names the database and the data directory.
    out : pathlib.Path
        The ``.tar.gz`` to write; written under a temporary name and renamed when complete,
        so a failed backup never leaves a truncated archive under that name.

    Returns
    -------
    BackupReport

    Raises
    ------
    BackupError
        If the database cannot be read (or ``pg_dump`` is missing or fails), or rows kept
        losing their files during `SNAPSHOT_ROUNDS` snapshots.

    Notes
    -----
    Safe while the server runs: see the module for the order of the database and the files.
    """
    out = out.expanduser().resolve()
    if not out.parent.is_dir():
        raise BackupError(f"{out}: directory {out.parent} does not exist")
    url = make_url(settings.database_url)
    backend = _backend(url)
    sqlite_db = _sqlite_path(url)
    if sqlite_db is not None and not sqlite_db.is_file():
        raise BackupError(f"database {sqlite_db} does not exist: nothing to back up")
    revision = _alembic_revision(settings)
    db_member = SQLITE_MEMBER if sqlite_db is not None else PGDUMP_MEMBER

    staging = Path(tempfile.mkdtemp(prefix=BACKUP_STAGING_PREFIX, dir=out.parent))
    tmp_archive = out.with_name(f".{out.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        staged: set[str] = set()
        for _ in range(SNAPSHOT_ROUNDS):
            shutil.rmtree(staging / "database", ignore_errors=True)
            shutil.rmtree(staging / DATA_PREFIX, ignore_errors=True)
            (staging / "database").mkdir()
            named = _snapshot_database(settings, url, staging / db_member)
            crash_point("backup.between_database_and_files")
            # The files the snapshot's rows name, first: each is copied whole while it exists.
            gone = [
                rel
                for rel in sorted(named)
                if not _stage(settings.data_dir / rel, staging / (DATA_PREFIX + rel))
            ]
            if not gone:
                staged = named
                break
        else:
            raise BackupError(
                f"rows lost their files during each of {SNAPSHOT_ROUNDS} database snapshots "
                f"(e.g. {gone[0]}): the data is changing too fast; try again"
            )
        # Then everything else (the signing key, files no row names yet).
        for rel_path in _data_files(settings, also_exclude={out, tmp_archive}):
            rel = rel_path.as_posix()
            if rel not in staged and _stage(settings.data_dir / rel, staging / (DATA_PREFIX + rel)):
                staged.add(rel)
        members = [db_member, *(DATA_PREFIX + rel for rel in sorted(staged))]

        # Checksums of the staged copies: what is hashed is exactly what is archived.
        files = {
            m: {"sha256": _sha256_file(staging / m), "size": (staging / m).stat().st_size}
            for m in members
        }
        manifest: dict[str, Any] = {
            "format": BACKUP_FORMAT,
            "version": BACKUP_VERSION,
            "created_at": datetime.now(UTC).isoformat(),
            "roadload_version": _roadload_version(),
            "database": {"backend": backend, "member": db_member, "revision": revision},
            "files": files,
        }
        (staging / MANIFEST_NAME).write_text(json.dumps(manifest, indent=1), encoding="utf-8")

        # The archive holds password hashes and the signing key: readable by the owner only.
        fd = os.open(tmp_archive, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as raw, tarfile.open(fileobj=raw, mode="w:gz") as tar:
            # The manifest first, so a reader learns what to expect before the payload.
            for member in [MANIFEST_NAME, *members]:
                _add_file(tar, staging / member, member)
            raw.flush()
            os.fsync(raw.fileno())
        os.replace(tmp_archive, out)
    finally:
        tmp_archive.unlink(missing_ok=True)
        shutil.rmtree(staging, ignore_errors=True)
    return BackupReport(
        path=out,
        backend=backend,
        revision=revision,
        data_files=len(staged),
        size_bytes=out.stat().st_size,
    )


def _add_file(tar: tarfile.TarFile, path: Path, name: str) -> None:
    info = tarfile.TarInfo(name)
    st = path.stat()
    info.size = st.st_size
    info.mtime = int(st.st_mtime)
    # Neutral ownership and mode: the archive is restored by whoever runs the server there.
    info.mode = 0o600
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    with path.open("rb") as fh:
        tar.addfile(info, fh)


def _roadload_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("roadload")
    except PackageNotFoundError:
        return "unknown"
