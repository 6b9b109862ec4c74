"""Restore a `roadload_service.backup` archive into a deployment (``roadload restore``).

The archive's layout and what it leaves out are described in `roadload_service.backup`.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sqlite3
import tarfile
import tempfile
import uuid
import zlib
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import IO, Any

from sqlalchemy import inspect
from sqlalchemy.engine import URL, make_url

from roadload_service.backup import (
    _CHUNK,
    _SQLITE_SIDECARS,
    BACKUP_FORMAT,
    BACKUP_VERSION,
    DATA_PREFIX,
    MANIFEST_NAME,
    PGDUMP_MEMBER,
    RESTORE_STAGING_PREFIX,
    SQLITE_MEMBER,
    BackupError,
    _backend,
    _data_files,
    _embedded_broker_files,
    _pg_env_and_dsn,
    _pg_tool,
    _run_pg,
    _sqlite_path,
)
from roadload_service.db import create_db_engine
from roadload_service.ops import data_dir_lock
from roadload_service.settings import Settings


@dataclass
class RestoreReport:
    """What `restore` did.

    Attributes
    ----------
    backend : str
        ``sqlite`` or ``postgresql``.
    revision : str or None
        The restored database's Alembic revision (from the manifest).
    data_files : int
        Files restored into the data directory.
    replaced : bool
        Whether a non-empty target was replaced (``force``).
    created_at : str
        When the backup was made.
    """

    backend: str
    revision: str | None
    data_files: int
    replaced: bool
    created_at: str
    notes: list[str] = field(default_factory=list)


def _safe_member_name(name: str) -> bool:
    path = PurePosixPath(name)
    return (
        bool(name)
        and not path.is_absolute()
        and ".." not in path.parts
        and "\\" not in name
        and path.as_posix() == name
    )


def _copy_stream(src: IO[bytes], target: Path) -> tuple[str, int]:
    digest = hashlib.sha256()
    size = 0
    with target.open("xb") as out:
        while chunk := src.read(_CHUNK):
            digest.update(chunk)
            size += len(chunk)
            out.write(chunk)
    return digest.hexdigest(), size


def _check_manifest(doc: Any, archive: Path) -> dict[str, Any]:
    where = f"{archive}: "
    if not isinstance(doc, dict) or doc.get("format") != BACKUP_FORMAT:
        raise BackupError(where + "not a roadload backup (its manifest has another format)")
    if doc.get("version") != BACKUP_VERSION:
        raise BackupError(
            where + f"backup format version {doc.get('version')!r} is not supported "
            f"(this roadload reads version {BACKUP_VERSION})"
        )
    db = doc.get("database")
    files = doc.get("files")
    if (
        not isinstance(db, dict)
        or db.get("backend") not in ("sqlite", "postgresql")
        or db.get("member") not in (SQLITE_MEMBER, PGDUMP_MEMBER)
        or not isinstance(files, dict)
        or db["member"] not in files
        or not all(
            isinstance(k, str)
            and _safe_member_name(k)
            and (k == db["member"] or k.startswith(DATA_PREFIX))
            and isinstance(v, dict)
            and isinstance(v.get("sha256"), str)
            and isinstance(v.get("size"), int)
            for k, v in files.items()
        )
    ):
        raise BackupError(where + "its manifest is malformed")
    return doc


def _extract_verified(archive: Path, staging: Path) -> dict[str, Any]:
    """Extract ``archive`` into ``staging``, checking every member against the manifest.

    Nothing outside ``staging`` is written; any problem raises `BackupError`.
    """
    where = f"{archive}: "
    manifest: dict[str, Any] | None = None
    seen: dict[str, tuple[str, int]] = {}
    try:
        with tarfile.open(archive, mode="r:gz") as tar:
            for info in tar:
                name = info.name
                if not info.isfile() or not _safe_member_name(name):
                    raise BackupError(where + f"unexpected member {name!r}")
                src = tar.extractfile(info)
                if src is None:
                    raise BackupError(where + f"unreadable member {name!r}")
                if name == MANIFEST_NAME:
                    if manifest is not None:
                        raise BackupError(where + "two manifests")
                    manifest = _check_manifest(json.loads(src.read().decode("utf-8")), archive)
                    continue
                # The manifest comes first; a member it does not list is refused right away.
                if manifest is None or name not in manifest["files"] or name in seen:
                    raise BackupError(where + f"unexpected member {name!r}")
                target = staging / name
                target.parent.mkdir(parents=True, exist_ok=True)
                seen[name] = _copy_stream(src, target)
    except BackupError:
        raise
    except FileNotFoundError:
        raise BackupError(f"{archive}: no such file") from None
    except IsADirectoryError:
        raise BackupError(f"{archive}: is a directory") from None
    except (tarfile.TarError, EOFError, zlib.error, OSError, UnicodeDecodeError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise BackupError(where + f"not a readable backup archive ({reason})") from None
    except json.JSONDecodeError:
        raise BackupError(where + "its manifest is not valid JSON") from None
    if manifest is None:
        raise BackupError(where + "no manifest.json: not a roadload backup")
    for name, expected in manifest["files"].items():
        if name not in seen:
            raise BackupError(where + f"{name} is missing")
        digest, size = seen[name]
        if size != expected["size"] or digest != expected["sha256"]:
            raise BackupError(where + f"checksum mismatch on {name}: the archive is corrupted")
    return manifest


def _database_is_empty(settings: Settings) -> bool:
    url = make_url(settings.database_url)
    path = _sqlite_path(url)
    if path is not None and not path.exists():
        return True  # not created yet; connecting would create it
    engine = create_db_engine(settings)
    try:
        return not inspect(engine).get_table_names()
    finally:
        engine.dispose()


def _check_revision_known(revision: Any, archive: Path) -> None:
    if revision is None:
        return
    from alembic.script import ScriptDirectory

    from roadload_service.migrations import alembic_config

    script = ScriptDirectory.from_config(alembic_config(Settings()))
    try:
        found = script.get_revision(str(revision))
    except Exception:
        found = None
    if found is None:
        raise BackupError(
            f"{archive}: database revision {revision} is unknown to this roadload (the backup "
            "comes from a newer version): upgrade roadload first"
        )


class _FileSwap:
    """Replace the data directory's files by the restored ones, reversibly.

    Every current file is moved aside (a rename, on the same file system), then the restored
    files are moved in. `rollback` undoes both; `commit` deletes the old files.
    """

    def __init__(self, root: Path, current: list[Path], new_root: Path, old_root: Path) -> None:
        self.root = root
        self.current = current
        self.new_root = new_root
        self.old_root = old_root
        self.moved_out: list[Path] = []
        self.moved_in: list[Path] = []

    def apply(self, restored: list[Path]) -> None:
        for rel in self.current:
            aside = self.old_root / rel
            aside.parent.mkdir(parents=True, exist_ok=True)
            os.replace(self.root / rel, aside)
            self.moved_out.append(rel)
        for rel in restored:
            target = self.root / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(self.new_root / rel, target)
            self.moved_in.append(rel)

    def rollback(self) -> None:
        for rel in reversed(self.moved_in):
            os.replace(self.root / rel, self.new_root / rel)
        for rel in reversed(self.moved_out):
            target = self.root / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(self.old_root / rel, target)
        self.moved_in.clear()
        self.moved_out.clear()


def _swap_sqlite(restored: Path, target: Path, token: str) -> list[tuple[Path, Path]]:
    """Put ``restored`` in place of the SQLite database ``target`` (and drop its WAL/SHM).

    Returns the (original, aside) renames done, for `_unswap_sqlite`. The old WAL must go with
    the old file: SQLite would replay it into the restored database and corrupt it.
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    incoming = target.with_name(f".{target.name}.{token}.new")
    # A copy rather than a rename: the database may be on another file system than the data
    # directory's parent, where the staging directory is.
    shutil.copyfile(restored, incoming)
    with incoming.open("rb") as fh:
        os.fsync(fh.fileno())
    done: list[tuple[Path, Path]] = []
    try:
        for path in [target, *(target.with_name(target.name + s) for s in _SQLITE_SIDECARS)]:
            if path.exists():
                aside = path.with_name(f".{path.name}.{token}.old")
                os.replace(path, aside)
                done.append((path, aside))
        os.replace(incoming, target)
    except BaseException:
        _unswap_sqlite(done)
        incoming.unlink(missing_ok=True)
        raise
    return done


def _unswap_sqlite(done: list[tuple[Path, Path]]) -> None:
    for original, aside in reversed(done):
        os.replace(aside, original)


def restore(settings: Settings, archive: Path, *, force: bool = False) -> RestoreReport:
    """Restore a `backup` archive into the database and data directory of ``settings``.

    Parameters
    ----------
    settings : Settings
        The target: its database must be of the archive's backend.
    archive : pathlib.Path
        A ``.tar.gz`` written by `backup`.
    force : bool
        Replace a target whose database has tables or whose data directory has files.

    Returns
    -------
    RestoreReport

    Raises
    ------
    BackupError
        If the archive is unreadable, corrupted, from another format version or backend, the
        target is not empty and ``force`` is false, or the database restore fails. In every
        case the target is left as it was.

    Notes
    -----
    Stop the server and workers first: a restore replaces the database under them.

    The order makes a failure harmless: (1) the whole archive is extracted into a staging
    directory and every checksum verified; (2) the data directory's files are moved aside and
    the restored ones moved in (renames, undone on failure); (3) the database is replaced: for
    SQLite by renaming the restored file over the old one, for PostgreSQL by ``pg_restore
    --single-transaction`` (all or nothing); a failure there moves the old files back.
    """
    archive = archive.expanduser().resolve()
    url = make_url(settings.database_url)
    backend = _backend(url)
    _sqlite_path(url)  # refuses an in-memory database
    root = settings.data_dir
    root.parent.mkdir(parents=True, exist_ok=True)
    # Inside the data directory's parent: the same file system as the data directory, so
    # moving files in and out is a rename, and outside the directory being replaced.
    staging = Path(tempfile.mkdtemp(prefix=RESTORE_STAGING_PREFIX, dir=root.parent))
    try:
        # Everything about the archive is checked before the target is touched (not even
        # its lock file is created for an archive that will be refused).
        manifest = _extract_verified(archive, staging / "new")
        db_info = manifest["database"]
        if db_info["backend"] != backend:
            raise BackupError(
                f"{archive}: a {db_info['backend']} backup cannot be restored into a {backend} "
                "database"
            )
        _check_revision_known(db_info.get("revision"), archive)
        if db_info["backend"] == "sqlite":
            _verify_sqlite_file(staging / "new" / SQLITE_MEMBER, archive)
        # Held for the rest: a server started meanwhile finds the lock taken and refuses.
        with data_dir_lock(root):
            return _replace_target(settings, manifest, force, staging)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _replace_target(
    settings: Settings, manifest: dict[str, Any], force: bool, staging: Path
) -> RestoreReport:
    url = make_url(settings.database_url)
    backend = _backend(url)
    sqlite_db = _sqlite_path(url)
    root = settings.data_dir
    db_info = manifest["database"]

    current = list(_data_files(settings))
    non_empty = bool(current) or not _database_is_empty(settings)
    if non_empty and not force:
        raise BackupError(
            f"the target is not empty (database {url.render_as_string(hide_password=True)}"
            f", data directory {root}): pass --force to replace it"
        )
    restored = [
        Path(PurePosixPath(m).relative_to(DATA_PREFIX.rstrip("/")))
        for m in manifest["files"]
        if m.startswith(DATA_PREFIX)
    ]
    new_root = staging / "new" / DATA_PREFIX.rstrip("/")
    root.mkdir(parents=True, exist_ok=True)
    # The embedded broker's queue goes too: its messages name rows of the database being
    # replaced. The reaper re-sends whatever the restored job rows say is unfinished.
    broker = [
        p.relative_to(root)
        for p in _embedded_broker_files(settings)
        if p.is_file() and p.is_relative_to(root)
    ]
    swap = _FileSwap(root, [*current, *broker], new_root, staging / "old")
    try:
        swap.apply(restored)
        if sqlite_db is not None:
            token = uuid.uuid4().hex[:8]
            asides = _swap_sqlite(staging / "new" / SQLITE_MEMBER, sqlite_db, token)
            for _, aside in asides:
                aside.unlink(missing_ok=True)
        else:
            _pg_restore(url, staging / "new" / PGDUMP_MEMBER, clean=non_empty)
    except BaseException:
        swap.rollback()
        raise
    return RestoreReport(
        backend=backend,
        revision=db_info.get("revision"),
        data_files=len(restored),
        replaced=non_empty,
        created_at=str(manifest.get("created_at", "")),
    )


def _verify_sqlite_file(path: Path, archive: Path) -> None:
    try:
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            result = conn.execute("PRAGMA integrity_check").fetchone()
        finally:
            conn.close()
    except sqlite3.Error as exc:
        raise BackupError(f"{archive}: the database in it is not readable ({exc})") from None
    if result is None or result[0] != "ok":
        raise BackupError(f"{archive}: the database in it fails SQLite's integrity check")


def _pg_restore(url: URL, dump: Path, *, clean: bool) -> None:
    env, dsn = _pg_env_and_dsn(url)
    argv = [
        _pg_tool("pg_restore"),
        # One transaction: a failure part-way leaves the database exactly as it was.
        "--single-transaction",
        "--exit-on-error",
        # The target's owner and grants, not the source machine's roles.
        "--no-owner",
        "--no-privileges",
        f"--dbname={dsn}",
    ]
    if clean:
        argv += ["--clean", "--if-exists"]
    _run_pg([*argv, str(dump)], env, "pg_restore")
