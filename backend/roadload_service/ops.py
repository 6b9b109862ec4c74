"""Operations the ``roadload`` console script runs on a deployment: users, backup and restore.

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
on demand), the lock of a running server and the staging directories of a restore in progress.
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
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path, PurePosixPath
from typing import IO, Any

from sqlalchemy import inspect, select
from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from roadload_service.audit.models import AuditEntry
from roadload_service.auth.models import Role, User
from roadload_service.db import create_db_engine
from roadload_service.security import hash_password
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

SERVE_LOCK_NAME = "serve.lock"
"""File in the data directory that ``roadload serve`` holds locked while it runs (not backed up)."""

RESTORE_STAGING_PREFIX = ".roadload-restore-"
BACKUP_STAGING_PREFIX = ".roadload-backup-"
_SQLITE_SIDECARS = ("-wal", "-shm", "-journal")
_CHUNK = 1024 * 1024
_MAX_USERNAME = 64  # the column's length
_PG_TIMEOUT_S = 3600.0  # a dump of a large database takes minutes, not hours


class OpsError(ValueError):
    """An operation refused or failed for a reason the user can act on; one line of text.

    A `ValueError`, so the console script prints it as one line and exits with code 2.
    """


class UserExistsError(OpsError):
    """A user of that name exists already."""


class BackupError(OpsError):
    """A backup could not be written, or an archive is not a valid roadload backup."""


class DataDirBusyError(OpsError):
    """A ``roadload serve`` holds the data directory."""


# -- the serve lock ---------------------------------------------------------------------------
@contextmanager
def data_dir_lock(data_dir: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``data_dir`` for the duration of the block.

    ``roadload serve`` holds it while it runs, so a second server on the same directory and a
    restore under a running server are refused instead of corrupting the data. The lock is an
    ``flock`` on `SERVE_LOCK_NAME`: the kernel releases it when the process dies, however it
    dies, so a crash never leaves a stale lock.

    Raises
    ------
    DataDirBusyError
        If another process holds it.
    """
    import fcntl

    data_dir.mkdir(parents=True, exist_ok=True)
    fd = os.open(data_dir / SERVE_LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o600)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DataDirBusyError(
                f"{data_dir} is in use by a running `roadload serve`: stop it first"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield
    finally:
        os.close(fd)  # closing releases the lock


# -- users ------------------------------------------------------------------------------------
def create_user(session: Session, username: str, role: str, password: str) -> User:
    """Create a user, record it in the audit log, and commit.

    Parameters
    ----------
    session : sqlalchemy.orm.Session
        A session on a migrated database.
    username : str
        1 to 64 characters, no whitespace.
    role : str
        ``viewer``, ``engineer`` or ``admin``.
    password : str
        The plaintext password; only its argon2id hash is stored.

    Returns
    -------
    User
        The new row.

    Raises
    ------
    UserExistsError
        If the username is taken.
    OpsError
        If the username, role or password is not acceptable.
    """
    if not username or len(username) > _MAX_USERNAME or any(c.isspace() for c in username):
        raise OpsError(f"invalid username {username!r}: 1 to {_MAX_USERNAME} characters, no spaces")
    try:
        role_value = Role(role).value
    except ValueError:
        choices = ", ".join(r.value for r in Role)
        raise OpsError(f"unknown role {role!r}: choose one of {choices}") from None
    if not password:
        raise OpsError("the password must not be empty")
    if session.scalar(select(User.id).where(User.username == username)) is not None:
        raise UserExistsError(f"user {username!r} already exists")
    user = User(username=username, password_hash=hash_password(password), role=role_value)
    try:
        # A concurrent creation of the same name fails on the unique constraint; the savepoint
        # turns it into the same error as the check above.
        with session.begin_nested():
            session.add(user)
    except IntegrityError:
        raise UserExistsError(f"user {username!r} already exists") from None
    session.add(
        AuditEntry(
            actor_id=None,
            action="user.create",
            object_type="user",
            object_id=user.id,
            detail={"username": username, "role": role_value, "via": "cli"},
        )
    )
    session.commit()
    return user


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
            if not (here == root and d == NUMBA_CACHE_DIRNAME)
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
        If the database cannot be read (or ``pg_dump`` is missing or fails).

    Notes
    -----
    The database is copied before the files. A row that names a file is committed after the
    file is written, so every file a copied row names is already there when the files are
    copied; files newer than the database copy are harmless extras.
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

    staging = Path(tempfile.mkdtemp(prefix=BACKUP_STAGING_PREFIX, dir=out.parent))
    tmp_archive = out.with_name(f".{out.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        (staging / "database").mkdir()
        if sqlite_db is not None:
            db_member = SQLITE_MEMBER
            try:
                _sqlite_copy(sqlite_db, staging / db_member, settings.sqlite_busy_timeout_ms)
            except sqlite3.Error as exc:
                raise BackupError(f"could not copy the database {sqlite_db}: {exc}") from None
        else:
            db_member = PGDUMP_MEMBER
            env, dsn = _pg_env_and_dsn(url)
            _run_pg(
                [_pg_tool("pg_dump"), "--format=custom", f"--file={staging / db_member}", dsn],
                env,
                "pg_dump",
            )

        members = [db_member]
        count = 0
        for rel in _data_files(settings, also_exclude={out, tmp_archive}):
            member = DATA_PREFIX + rel.as_posix()
            target = staging / member
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                shutil.copy2(settings.data_dir / rel, target)
            except FileNotFoundError:
                continue  # removed since the walk saw it (a temporary file renamed away)
            members.append(member)
            count += 1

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
        data_files=count,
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


# -- restore ----------------------------------------------------------------------------------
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
