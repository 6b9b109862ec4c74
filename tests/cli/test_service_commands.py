"""The service commands of the console script: db, admin, backup/restore, api, worker, serve.

Real databases (SQLite; PostgreSQL when reachable) and real processes on loopback. Every wait
has a timeout and every process started here is killed in a finalizer.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import tarfile
import time
import urllib.error
import urllib.parse
import urllib.request
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import create_engine, select, text
from sqlalchemy.engine import make_url

from roadload_cli.main import build_parser, main
from roadload_cli.service_commands import (
    WorkerSupervisor,
    celery_worker_args,
    register,
)
from roadload_service.auth.models import User
from roadload_service.db import create_db_engine, session_factory
from roadload_service.migrations import current_revision, head_revision
from roadload_service.security import verify_password
from roadload_service.settings import Settings, get_settings

REQUIRE = os.environ.get("ROADLOAD_REQUIRE_SERVICES") == "1"
POSTGRES_URL = os.environ.get(
    "ROADLOAD_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
ROADLOAD_VARS = (
    "ROADLOAD_DATA_DIR",
    "ROADLOAD_DATABASE_URL",
    "ROADLOAD_BROKER_URL",
    "ROADLOAD_ADMIN_PASSWORD",
    "ROADLOAD_SECRET_KEY",
)
ADMIN_PASSWORD = "correct horse battery staple"


# -- helpers ----------------------------------------------------------------------------------
def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """Run the console script in-process; return (exit code, stdout, stderr)."""
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse errors
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def run_ok(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    code, out, err = run(argv, capsys)
    assert code == 0, err
    return out


def run_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    code, out, err = run(argv, capsys)
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture
def env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A clean ROADLOAD_* environment naming a fresh SQLite setup; returns its data dir."""
    for var in ROADLOAD_VARS:
        monkeypatch.delenv(var, raising=False)
    data = tmp_path / "data"
    monkeypatch.setenv("ROADLOAD_DATA_DIR", str(data))
    monkeypatch.setenv("ROADLOAD_ADMIN_PASSWORD", ADMIN_PASSWORD)
    get_settings.cache_clear()
    yield data
    get_settings.cache_clear()


def settings_now() -> Settings:
    get_settings.cache_clear()
    return get_settings()


def users(settings: Settings | None = None) -> dict[str, tuple[str, str]]:
    """username -> (role, password hash) of the database in the environment."""
    engine = create_db_engine(settings or settings_now())
    try:
        with session_factory(engine)() as session:
            rows = session.scalars(select(User).order_by(User.id)).all()
            return {u.username: (u.role, u.password_hash) for u in rows}
    finally:
        engine.dispose()


def data_snapshot(root: Path) -> dict[str, str]:
    """relative path -> SHA-256 of the data directory's files (the database files excluded)."""
    if not root.exists():
        return {}
    out = {}
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root).as_posix()
        # serve.lock is the running server's lock, not data (restore holds it too).
        skip = ("roadload.db", "broker.sqlite", "numba-cache", "serve.lock")
        if path.is_file() and not rel.startswith(skip):
            out[rel] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def set_stdin(monkeypatch: pytest.MonkeyPatch, content: str) -> None:
    monkeypatch.setattr(sys, "stdin", io.StringIO(content))


# -- registration and imports -------------------------------------------------------------------
def test_registered_in_the_console_script() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    choices: Any = sub.choices
    for name in ("db", "admin", "backup", "restore", "api", "worker", "serve"):
        assert name in choices
    exe = shutil.which("roadload")
    assert exe is not None, "the console script is not installed"
    done = subprocess.run(
        [exe, "serve", "--help"], capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode == 0, done.stderr
    assert "--workers" in done.stdout and "--data-dir" in done.stdout


def test_register_on_a_fresh_parser() -> None:
    import argparse

    from roadload_cli.parsing import Parser

    parser = Parser(prog="roadload")
    register(parser.add_subparsers(dest="command", required=True, parser_class=Parser))
    args = parser.parse_args(["serve", "--workers", "3", "--port", "9000"])
    assert (args.workers, args.port, args.host, args.data_dir) == (
        3,
        9000,
        "127.0.0.1",
        "./roadload-data",
    )
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(["serve", "--workers", "0"])
    assert exc.value.code == 2
    assert isinstance(parser, argparse.ArgumentParser)


def test_numerical_commands_do_not_import_the_service() -> None:
    code = (
        "import sys\n"
        "from roadload_cli.main import build_parser\n"
        "build_parser().parse_args(['road', 'identify', 'x.csv'])\n"
        "bad = [m for m in ('roadload_service', 'roadload_worker', 'uvicorn', 'celery', "
        "'fastapi', 'sqlalchemy') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode == 0, done.stderr


# -- db ---------------------------------------------------------------------------------------
def test_db_upgrade_and_downgrade(env: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = run_ok(["db", "upgrade"], capsys)
    settings = settings_now()
    assert current_revision(settings) == head_revision()
    assert "revision empty ->" in out
    assert settings.database_url.startswith("sqlite:///") and str(env) in settings.database_url
    run_ok(["db", "upgrade"], capsys)  # idempotent
    run_ok(["db", "downgrade", "--revision", "base"], capsys)
    assert current_revision(settings) is None
    run_ok(["db", "upgrade", "--revision", "head"], capsys)
    assert current_revision(settings) == head_revision()


def test_db_errors_are_one_line(env: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert "revision" in run_error(["db", "upgrade", "--revision", "nope"], capsys)
    assert "--revision" in run_error(["db", "downgrade"], capsys)


def test_seed_prints_a_generated_admin_password_once(
    env: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("ROADLOAD_ADMIN_PASSWORD")
    out = run_ok(["db", "upgrade", "--seed"], capsys)
    lines = [ln for ln in out.splitlines() if ln.startswith("admin password")]
    assert len(lines) == 1, out
    password = lines[0].rsplit(" ", 1)[1]
    assert verify_password(users()["admin"][1], password)
    again = run_ok(["db", "upgrade", "--seed"], capsys)
    assert "password" not in again
    assert "nothing" in again


# -- admin ------------------------------------------------------------------------------------
def test_create_user_with_a_generated_password(
    env: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_ok(["db", "upgrade"], capsys)
    out = run_ok(["admin", "create-user", "erin", "--role", "engineer"], capsys)
    line = next(ln for ln in out.splitlines() if ln.startswith("password"))
    password = line.rsplit(" ", 1)[1]
    role, password_hash = users()["erin"]
    assert role == "engineer"
    assert verify_password(password_hash, password)
    assert password not in password_hash


def test_create_user_password_from_stdin(
    env: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    run_ok(["db", "upgrade"], capsys)
    set_stdin(monkeypatch, "s3cret pass\n")
    out = run_ok(["admin", "create-user", "frank", "--role", "viewer", "--password-stdin"], capsys)
    assert "s3cret" not in out
    assert verify_password(users()["frank"][1], "s3cret pass")
    # The creation is in the audit log.
    engine = create_db_engine(settings_now())
    with engine.connect() as conn:
        actions = conn.execute(text("SELECT action, detail FROM audit_log")).all()
    engine.dispose()
    assert any(a == "user.create" and "frank" in str(d) for a, d in actions)


def test_create_user_errors(
    env: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    assert "not migrated" in run_error(["admin", "create-user", "gina", "--role", "viewer"], capsys)
    run_ok(["db", "upgrade"], capsys)
    run_ok(["admin", "create-user", "gina", "--role", "viewer"], capsys)
    assert "already exists" in run_error(
        ["admin", "create-user", "gina", "--role", "admin"], capsys
    )
    assert "invalid choice" in run_error(["admin", "create-user", "hal", "--role", "god"], capsys)
    assert "username" in run_error(["admin", "create-user", "a b", "--role", "viewer"], capsys)
    set_stdin(monkeypatch, "\n")
    assert "no password" in run_error(
        ["admin", "create-user", "ivy", "--role", "viewer", "--password-stdin"], capsys
    )
    assert set(users()) == {"gina"}


# -- backup / restore (SQLite) ----------------------------------------------------------------
@pytest.fixture
def seeded(env: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> Path:
    """A migrated, seeded setup with an extra user and files in the data directory."""
    run_ok(["db", "upgrade", "--seed"], capsys)
    set_stdin(monkeypatch, "dora's password\n")
    run_ok(["admin", "create-user", "dora", "--role", "engineer", "--password-stdin"], capsys)
    (env / "measurements" / "2026").mkdir(parents=True)
    (env / "measurements" / "2026" / "drive.bin").write_bytes(os.urandom(50_000))
    (env / "notes.txt").write_text("kept\n", encoding="utf-8")
    return env


def test_backup_and_restore_round_trip(
    seeded: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before_users, before_files = users(), data_snapshot(seeded)
    assert "dora" in before_users and "measurements/2026/drive.bin" in before_files
    archive = tmp_path / "backup.tar.gz"
    out = run_ok(["backup", "--out", str(archive)], capsys)
    assert "wrote" in out and archive.is_file()
    assert archive.stat().st_mode & 0o077 == 0  # secrets inside: owner only
    with tarfile.open(archive) as tar:
        names = tar.getnames()
    assert names[0] == "manifest.json"
    assert "data/measurements/2026/drive.bin" in names
    assert not any(n.startswith("data/roadload.db") for n in names)

    shutil.rmtree(seeded)  # wipe
    assert not seeded.exists()
    run_ok(["restore", str(archive)], capsys)
    assert users() == before_users
    assert data_snapshot(seeded) == before_files
    assert verify_password(users()["dora"][1], "dora's password")
    assert current_revision(settings_now()) == head_revision()


def test_restore_refuses_a_non_empty_target_unless_forced(
    seeded: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    archive = tmp_path / "backup.tar.gz"
    run_ok(["backup", "--out", str(archive)], capsys)
    backed_up_users, backed_up_files = users(), data_snapshot(seeded)
    run_ok(["admin", "create-user", "late", "--role", "viewer"], capsys)
    (seeded / "after-backup.txt").write_text("new\n", encoding="utf-8")
    (seeded / "broker.sqlite").write_bytes(b"queued messages of the old database")
    now_users, now_files = users(), data_snapshot(seeded)

    assert "--force" in run_error(["restore", str(archive)], capsys)
    assert users() == now_users and data_snapshot(seeded) == now_files

    run_ok(["restore", str(archive), "--force"], capsys)
    # The target becomes exactly the backup: later users and files are gone.
    assert users() == backed_up_users
    assert data_snapshot(seeded) == backed_up_files
    # The embedded queue named rows of the replaced database: emptied.
    assert not (seeded / "broker.sqlite").exists()


def _flip(data: bytes, at: int) -> bytes:
    return data[:at] + bytes([data[at] ^ 0xFF]) + data[at + 1 :]


def _rewrite_archive(src: Path, dst: Path, change: Callable[[str, bytes], bytes]) -> None:
    with tarfile.open(src) as tar_in, tarfile.open(dst, "w:gz") as tar_out:
        for info in tar_in:
            fh = tar_in.extractfile(info)
            assert fh is not None
            content = change(info.name, fh.read())
            info.size = len(content)
            tar_out.addfile(info, io.BytesIO(content))


def test_a_corrupted_archive_changes_nothing(
    seeded: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    archive = tmp_path / "backup.tar.gz"
    run_ok(["backup", "--out", str(archive)], capsys)
    raw = archive.read_bytes()
    bad: dict[str, Path] = {}
    for label, content in {
        "flipped-middle": _flip(raw, len(raw) // 2),
        "flipped-late": _flip(raw, len(raw) * 3 // 4),
        "truncated": raw[: len(raw) // 2],
        "not-gzip": b"hello, I am not an archive\n",
    }.items():
        path = tmp_path / f"{label}.tar.gz"
        path.write_bytes(content)
        bad[label] = path

    def tamper(name: str, content: bytes) -> bytes:
        return _flip(content, 10) if name.endswith("drive.bin") else content

    _rewrite_archive(archive, tmp_path / "tampered.tar.gz", tamper)
    bad["tampered"] = tmp_path / "tampered.tar.gz"

    def newer(name: str, content: bytes) -> bytes:
        if name != "manifest.json":
            return content
        doc = json.loads(content)
        doc["version"] = 99
        return json.dumps(doc).encode()

    _rewrite_archive(archive, tmp_path / "newer.tar.gz", newer)
    bad["newer"] = tmp_path / "newer.tar.gz"

    before_users, before_files = users(), data_snapshot(seeded)
    db_bytes = (seeded / "roadload.db").read_bytes()
    for label, path in bad.items():
        message = run_error(["restore", str(path), "--force"], capsys)
        assert str(path) in message, (label, message)
        assert users() == before_users, label
        assert data_snapshot(seeded) == before_files, label
    assert "checksum mismatch" in run_error(["restore", str(bad["tampered"]), "--force"], capsys)
    assert "version 99" in run_error(["restore", str(bad["newer"]), "--force"], capsys)
    assert "no such file" in run_error(["restore", str(tmp_path / "missing.tar.gz")], capsys)
    assert (seeded / "roadload.db").read_bytes() == db_bytes
    assert not (seeded / "serve.lock").exists()  # not even the lock was taken
    # No staging directory is left behind.
    assert not [p for p in seeded.parent.iterdir() if p.name.startswith(".roadload-")]


def test_a_failure_while_replacing_puts_the_old_data_back(
    seeded: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import roadload_service.restore as ops

    archive = tmp_path / "backup.tar.gz"
    run_ok(["backup", "--out", str(archive)], capsys)
    (seeded / "after-backup.txt").write_text("new\n", encoding="utf-8")
    (seeded / "notes.txt").write_text("changed\n", encoding="utf-8")
    (seeded / "broker.sqlite").write_bytes(b"queue")
    before_users, before_files = users(), data_snapshot(seeded)

    def disk_full(*_: Any, **__: Any) -> Any:
        raise OSError("No space left on device")

    monkeypatch.setattr(ops, "_swap_sqlite", disk_full)
    assert "No space left" in run_error(["restore", str(archive), "--force"], capsys)
    assert data_snapshot(seeded) == before_files
    assert (seeded / "broker.sqlite").read_bytes() == b"queue"
    assert users() == before_users


def test_backup_includes_committed_rows_still_in_the_wal(
    seeded: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A server holding the database open: its commits sit in the WAL until a checkpoint.
    conn = sqlite3.connect(seeded / "roadload.db")
    try:
        conn.execute("PRAGMA journal_mode=WAL")
        conn.execute("PRAGMA wal_autocheckpoint=0")
        conn.execute(
            "INSERT INTO users (username, password_hash, role, disabled, created_at) "
            "VALUES ('walt', 'x', 'viewer', 0, '2026-01-01 00:00:00')"
        )
        conn.commit()
        assert (seeded / "roadload.db-wal").stat().st_size > 0
        archive = tmp_path / "live.tar.gz"
        run_ok(["backup", "--out", str(archive)], capsys)
    finally:
        conn.close()
    other = tmp_path / "elsewhere"
    monkeypatch.setenv("ROADLOAD_DATA_DIR", str(other))
    run_ok(["restore", str(archive)], capsys)
    assert "walt" in users()
    assert (other / "notes.txt").read_text(encoding="utf-8") == "kept\n"


def test_backup_errors(env: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert "does not exist" in run_error(["backup", "--out", str(tmp_path / "x.tar.gz")], capsys)
    run_ok(["db", "upgrade"], capsys)
    assert ".tar.gz" in run_error(["backup", "--out", str(tmp_path / "x.zip")], capsys)
    assert "does not exist" in run_error(
        ["backup", "--out", str(tmp_path / "no" / "x.tar.gz")], capsys
    )


# -- backup / restore (PostgreSQL) ------------------------------------------------------------
def _skip_or_fail(reason: str) -> None:
    if REQUIRE:
        pytest.fail(f"{reason} (ROADLOAD_REQUIRE_SERVICES=1)")
    pytest.skip(reason)


@pytest.fixture
def pg_urls() -> Iterator[tuple[str, str]]:
    """Two new, empty PostgreSQL databases (dropped afterwards)."""
    for tool in ("pg_dump", "pg_restore"):
        if shutil.which(tool) is None:
            _skip_or_fail(f"{tool} is not installed")
    admin = create_engine(
        POSTGRES_URL, isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 3}
    )
    names = [f"rl_bk_{uuid.uuid4().hex[:10]}_{x}" for x in ("src", "dst")]
    try:
        with admin.connect() as conn:
            for name in names:
                conn.execute(text(f'CREATE DATABASE "{name}"'))
    except Exception as exc:
        admin.dispose()
        _skip_or_fail(f"PostgreSQL at {POSTGRES_URL} unusable: {type(exc).__name__}: {exc}")
    base = make_url(POSTGRES_URL)
    try:
        yield (
            base.set(database=names[0]).render_as_string(hide_password=False),
            base.set(database=names[1]).render_as_string(hide_password=False),
        )
    finally:
        with admin.connect() as conn:
            for name in names:
                conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


def test_postgres_backup_and_restore_round_trip(
    env: Path,
    tmp_path: Path,
    pg_urls: tuple[str, str],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    src, dst = pg_urls
    monkeypatch.setenv("ROADLOAD_DATABASE_URL", src)
    run_ok(["db", "upgrade", "--seed"], capsys)
    run_ok(["admin", "create-user", "pat", "--role", "engineer"], capsys)
    (env / "uploads").mkdir(parents=True, exist_ok=True)
    (env / "uploads" / "m.bin").write_bytes(os.urandom(10_000))
    source_users, source_files = users(), data_snapshot(env)
    archive = tmp_path / "pg.tar.gz"
    assert "postgresql database" in run_ok(["backup", "--out", str(archive)], capsys)
    with tarfile.open(archive) as tar:
        assert "database/roadload.pgdump" in tar.getnames()

    target_dir = tmp_path / "target-data"
    monkeypatch.setenv("ROADLOAD_DATABASE_URL", dst)
    monkeypatch.setenv("ROADLOAD_DATA_DIR", str(target_dir))
    run_ok(["restore", str(archive)], capsys)
    assert users() == source_users
    assert data_snapshot(target_dir) == source_files
    assert current_revision(settings_now()) == head_revision()

    # Non-empty now: refused, then replaced with --force (the extra user disappears).
    run_ok(["admin", "create-user", "extra", "--role", "viewer"], capsys)
    assert "--force" in run_error(["restore", str(archive)], capsys)
    assert "extra" in users()
    run_ok(["restore", str(archive), "--force"], capsys)
    assert users() == source_users

    # A PostgreSQL archive is not restored into SQLite.
    monkeypatch.delenv("ROADLOAD_DATABASE_URL")
    monkeypatch.setenv("ROADLOAD_DATA_DIR", str(tmp_path / "sqlite-target"))
    assert "cannot be restored" in run_error(["restore", str(archive)], capsys)


def test_postgres_failed_restore_keeps_the_old_data(
    env: Path,
    tmp_path: Path,
    pg_urls: tuple[str, str],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import roadload_service.restore as ops

    src, _ = pg_urls
    monkeypatch.setenv("ROADLOAD_DATABASE_URL", src)
    run_ok(["db", "upgrade", "--seed"], capsys)
    env.mkdir(parents=True, exist_ok=True)
    (env / "a.txt").write_text("old\n", encoding="utf-8")
    archive = tmp_path / "pg.tar.gz"
    run_ok(["backup", "--out", str(archive)], capsys)
    run_ok(["admin", "create-user", "kept", "--role", "viewer"], capsys)
    (env / "a.txt").write_text("newer\n", encoding="utf-8")
    before_users, before_files = users(), data_snapshot(env)
    # pg_restore that fails part-way: "false" exits 1 after its single transaction rolled back.
    monkeypatch.setattr(ops, "_pg_tool", lambda name: shutil.which("false") or "/bin/false")
    assert "pg_restore failed" in run_error(["restore", str(archive), "--force"], capsys)
    assert users() == before_users
    assert data_snapshot(env) == before_files


# -- worker -----------------------------------------------------------------------------------
def test_worker_arguments() -> None:
    argv = celery_worker_args(3, "warning")
    assert argv[:3] == ["-A", "roadload_worker.app", "worker"]
    assert argv[argv.index("--pool") + 1] == "prefork"
    assert argv[argv.index("--concurrency") + 1] == "3"
    assert argv[argv.index("--loglevel") + 1] == "warning"
    assert "--without-mingle" in celery_worker_args(1, "info", embedded=True)


class Procs:
    """Processes started by a test, and the descendants seen, killed at the end."""

    def __init__(self) -> None:
        self.started: list[subprocess.Popen[bytes]] = []
        self.seen: set[int] = set()

    def start(self, argv: list[str], env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
        with log.open("ab") as fh:
            proc = subprocess.Popen(
                argv,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=fh,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        self.started.append(proc)
        return proc

    def kill_all(self) -> None:
        for proc in self.started:
            if proc.poll() is None:
                signal_quietly(proc.pid, signal.SIGKILL, group=True)
                proc.wait(10)
        for pid in self.seen:
            # Only processes still recognisable as ours: a pid may have been reused.
            if alive(pid) and "celery" in cmdline(pid):
                signal_quietly(pid, signal.SIGKILL)


def signal_quietly(pid: int, sig: int, *, group: bool = False) -> None:
    try:
        if group:
            os.killpg(pid, sig)
        else:
            os.kill(pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


@pytest.fixture
def procs() -> Iterator[Procs]:
    p = Procs()
    try:
        yield p
    finally:
        p.kill_all()


def _stat(pid: int) -> list[str] | None:
    try:
        raw = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    # The command name is in parentheses and may contain spaces; the fields after it are plain.
    return raw.rsplit(")", 1)[1].split()


def alive(pid: int) -> bool:
    fields = _stat(pid)
    return fields is not None and fields[0] not in ("Z", "X")


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except (FileNotFoundError, ProcessLookupError):
        return ""


def children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            fields = _stat(int(entry.name))
            if fields is not None and int(fields[1]) == pid and fields[0] not in ("Z", "X"):
                out.append(int(entry.name))
    return out


def descendants(pid: int) -> set[int]:
    found: set[int] = set()
    todo = [pid]
    while todo:
        for child in children(todo.pop()):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def nice_of(pid: int) -> int:
    fields = _stat(pid)
    assert fields is not None
    return int(fields[16])  # field 19 of /proc/PID/stat, counted after the command name


def wait_for(what: str, check: Callable[[], Any], timeout: float, interval: float = 0.2) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        value = check()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def http(method: str, url: str, data: dict[str, str] | None = None) -> tuple[int, Any]:
    body = urllib.parse.urlencode(data).encode() if data is not None else None
    request = urllib.request.Request(url, data=body, method=method)
    try:
        with urllib.request.urlopen(request, timeout=5) as response:
            return response.status, json.loads(response.read() or b"null")
    except urllib.error.HTTPError as exc:
        return exc.code, None
    except (urllib.error.URLError, ConnectionError, TimeoutError):
        return 0, None


def subprocess_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ROADLOAD_VARS}
    env.update(extra)
    return env


def roadload_exe() -> list[str]:
    exe = shutil.which("roadload")
    return [exe] if exe else [sys.executable, "-m", "roadload_cli.main"]


def test_worker_command_runs_celery(tmp_path: Path, procs: Procs) -> None:
    data = tmp_path / "data"
    env = subprocess_env(ROADLOAD_DATA_DIR=str(data))
    subprocess.run([*roadload_exe(), "db", "upgrade"], env=env, check=True, timeout=120)
    log = tmp_path / "worker.log"
    proc = procs.start([*roadload_exe(), "worker", "--concurrency", "1"], env, log)
    wait_for("the worker to be ready", lambda: b" ready." in log.read_bytes(), 120)
    # exec: the roadload process became Celery itself (same pid), with a prefork pool.
    assert "celery" in cmdline(proc.pid) and "prefork" in cmdline(proc.pid)
    procs.seen |= descendants(proc.pid)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == 0
    wait_for("the pool to exit", lambda: not any(alive(p) for p in procs.seen), 15)


# -- supervisor -------------------------------------------------------------------------------
def test_supervisor_restarts_a_dead_worker_and_stops_it(procs: Procs) -> None:
    sleeper = [sys.executable, "-c", "import time; time.sleep(120)"]
    sup = WorkerSupervisor(sleeper, dict(os.environ), restart_delay_s=0.2, stop_timeout_s=2)
    sup.start()
    try:
        first = wait_for("the first worker", lambda: sup.pid, 15)
        procs.seen.add(first)
        os.kill(first, signal.SIGKILL)
        second = wait_for("a restart", lambda: sup.pid if sup.pid not in (None, first) else 0, 15)
        procs.seen.add(second)
        assert sup.restarts == 1
    finally:
        sup.stop()
    assert sup.pid is None
    assert not alive(second)


# -- api / serve ------------------------------------------------------------------------------
def test_api_command_serves_the_app(tmp_path: Path, procs: Procs) -> None:
    port = free_port()
    env = subprocess_env(ROADLOAD_DATA_DIR=str(tmp_path / "data"))
    log = tmp_path / "api.log"
    proc = procs.start([*roadload_exe(), "api", "--port", str(port), "--migrate"], env, log)
    base = f"http://127.0.0.1:{port}"
    wait_for("/healthz", lambda: http("GET", base + "/healthz")[0] == 200, 60)
    assert http("GET", base + "/openapi.json")[0] == 200
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == 0, log.read_text()


def _token_of(base: str, username: str, password: str) -> str:
    status, body = http(
        "POST", base + "/api/v1/auth/token", {"username": username, "password": password}
    )
    assert status == 200, status
    return str(body["access_token"])


def _me(base: str, token: str) -> int:
    request = urllib.request.Request(
        base + "/api/v1/auth/me", headers={"Authorization": f"Bearer {token}"}
    )
    try:
        with urllib.request.urlopen(request, timeout=5) as response:
            return int(response.status)
    except urllib.error.HTTPError as exc:
        return exc.code


def _api_children(pid: int) -> set[int]:
    # uvicorn's supervisor spawns its server processes with multiprocessing (``spawn``); its
    # resource tracker is a child too and serves nothing.
    return {c for c in children(pid) if "resource_tracker" not in cmdline(c)}


def test_api_processes_share_the_port_and_are_restarted(tmp_path: Path, procs: Procs) -> None:
    port = free_port()
    password = "processes-share-a-key"
    env = subprocess_env(ROADLOAD_DATA_DIR=str(tmp_path / "data"), ROADLOAD_ADMIN_PASSWORD=password)
    log = tmp_path / "api.log"
    argv = [*roadload_exe(), "api", "--port", str(port), "--migrate", "--processes", "2"]
    proc = procs.start(argv, env, log)
    base = f"http://127.0.0.1:{port}"
    wait_for("/healthz", lambda: http("GET", base + "/healthz")[0] == 200, 90)
    servers = wait_for(
        "two API processes",
        lambda: (s := _api_children(proc.pid)) and (s if len(s) == 2 else None),
        60,
    )
    procs.seen |= servers
    # Both started from one data directory with no configured key: they signed with the same
    # generated one, so a token from one process is honoured by the other. Many requests on
    # fresh connections land on both (the kernel hands accepted connections to either).
    token = _token_of(base, "admin", password)
    assert all(_me(base, token) == 200 for _ in range(20))
    victim = min(servers)
    os.kill(victim, signal.SIGKILL)
    replaced = wait_for(
        "a replacement API process",
        lambda: (s := _api_children(proc.pid)) and len(s) == 2 and victim not in s and s,
        60,
    )
    procs.seen |= replaced
    wait_for("/healthz after the restart", lambda: http("GET", base + "/healthz")[0] == 200, 30)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == 0, log.read_text()
    wait_for("the API processes to exit", lambda: not any(alive(p) for p in procs.seen), 15)


def _celery_child(serve_pid: int) -> int:
    found = [p for p in children(serve_pid) if "celery" in cmdline(p)]
    return found[0] if len(found) == 1 else 0


def _token(base: str, password: str) -> int:
    status, _ = http(
        "POST", base + "/api/v1/auth/token", {"username": "admin", "password": password}
    )
    return status


def _has_token_route(base: str) -> bool:
    status, doc = http("GET", base + "/openapi.json")
    return status == 200 and "/api/v1/auth/token" in doc["paths"]


def _start_serve(
    procs: Procs, data: Path, log: Path, port: int, **env: str
) -> subprocess.Popen[bytes]:
    argv = [*roadload_exe(), "serve", "--port", str(port), "--data-dir", str(data)]
    proc = procs.start([*argv, "--workers", "1"], subprocess_env(**env), log)
    base = f"http://127.0.0.1:{port}"
    wait_for(
        "/healthz",
        lambda: proc.poll() is not None or http("GET", base + "/healthz")[0] == 200,
        90,
    )
    assert proc.poll() is None, log.read_text()
    return proc


def _stop_serve(proc: subprocess.Popen[bytes], sig: int, procs: Procs, log: Path) -> None:
    tree = descendants(proc.pid)
    assert tree, "serve has no children"
    procs.seen |= tree
    proc.send_signal(sig)
    assert proc.wait(60) == 0, log.read_text()[-3000:]
    wait_for("every child to exit", lambda: not any(alive(p) for p in tree), 20)


def test_serve_supervises_its_worker_and_keeps_its_data(tmp_path: Path, procs: Procs) -> None:
    data = tmp_path / "data"
    cache = os.environ.get("NUMBA_CACHE_DIR") or str(tmp_path / "numba")
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    log1 = tmp_path / "serve1.log"
    # First start without ROADLOAD_ADMIN_PASSWORD: the generated password is printed once.
    serve = _start_serve(procs, data, log1, port, NUMBA_CACHE_DIR=cache)
    assert http("GET", base + "/readyz")[0] == 200
    printed = [ln for ln in log1.read_text().splitlines() if ln.startswith("admin password")]
    assert len(printed) == 1, log1.read_text()
    password = printed[0].rsplit(" ", 1)[1]
    assert f"http://127.0.0.1:{port}" in log1.read_text()
    token_route = _has_token_route(base)
    if token_route:
        assert _token(base, password) == 200
        assert _token(base, "wrong") == 401
    for name in ("roadload.db", "broker.sqlite"):
        assert (data / name).is_file(), name

    # The worker: one Celery process, a child of serve, at a lower CPU priority.
    worker = wait_for("the celery worker", lambda: _celery_child(serve.pid), 60)
    assert "prefork" in cmdline(worker) and "--concurrency 1" in cmdline(worker)
    assert nice_of(worker) > nice_of(serve.pid)
    wait_for("its pool process", lambda: children(worker), 60)
    old_tree = {worker, *descendants(worker)}
    procs.seen |= old_tree

    # Killed outright: serve starts a new one, and the old pool does not linger.
    os.kill(worker, signal.SIGKILL)
    new = wait_for(
        "a restarted worker",
        lambda: p if (p := _celery_child(serve.pid)) not in (0, worker) else 0,
        30,
    )
    procs.seen.add(new)
    wait_for("the old pool to be gone", lambda: not any(alive(p) for p in old_tree), 20)
    assert "restarting the worker" in log1.read_text()
    wait_for("the new pool", lambda: children(new), 60)

    # Ctrl-C: everything stops, nothing is left behind.
    _stop_serve(serve, signal.SIGINT, procs, log1)

    # A restart reuses the data: same admin password, nothing printed, a different
    # ROADLOAD_ADMIN_PASSWORD does not reset it.
    log2 = tmp_path / "serve2.log"
    serve = _start_serve(
        procs, data, log2, port, NUMBA_CACHE_DIR=cache, ROADLOAD_ADMIN_PASSWORD="ignored-now"
    )
    assert "password" not in "\n".join(
        ln for ln in log2.read_text().splitlines() if ln.startswith("admin")
    )
    if token_route:
        assert _token(base, password) == 200
        assert _token(base, "ignored-now") == 401
    wait_for("the celery worker", lambda: _celery_child(serve.pid), 60)
    _stop_serve(serve, signal.SIGTERM, procs, log2)


def test_serve_refuses_a_port_in_use(tmp_path: Path, procs: Procs) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        log = tmp_path / "serve.log"
        argv = [*roadload_exe(), "serve", "--port", str(port), "--data-dir", str(tmp_path / "d")]
        proc = procs.start([*argv, "--workers", "1"], subprocess_env(), log)
        assert proc.wait(90) == 2, log.read_text()
        procs.seen |= descendants(proc.pid)
    assert "could not start the API" in log.read_text()


def test_serve_holds_its_data_dir_and_dies_with_its_worker(tmp_path: Path, procs: Procs) -> None:
    data = tmp_path / "data"
    cache = os.environ.get("NUMBA_CACHE_DIR") or str(tmp_path / "numba")
    env = subprocess_env(ROADLOAD_DATA_DIR=str(data), ROADLOAD_ADMIN_PASSWORD=ADMIN_PASSWORD)
    log = tmp_path / "serve.log"
    serve = _start_serve(
        procs, data, log, free_port(), NUMBA_CACHE_DIR=cache, ROADLOAD_ADMIN_PASSWORD="pw"
    )
    assert "admin user created with the password of ROADLOAD_ADMIN_PASSWORD" in log.read_text()
    worker = wait_for("the celery worker", lambda: _celery_child(serve.pid), 60)
    wait_for("its pool process", lambda: children(worker), 60)
    tree = descendants(serve.pid)
    procs.seen |= tree

    # A second server on the same directory is refused.
    second = subprocess.run(
        [*roadload_exe(), "serve", "--port", str(free_port()), "--data-dir", str(data)],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert second.returncode == 2, second.stderr
    assert "in use" in second.stderr.strip().splitlines()[-1]

    # A backup while it runs works; a restore underneath it is refused.
    archive = tmp_path / "live.tar.gz"
    cli = [*roadload_exe()]
    done = subprocess.run(
        [*cli, "backup", "--out", str(archive)], env=env, capture_output=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    done = subprocess.run(
        [*cli, "restore", str(archive), "--force"], env=env, capture_output=True, timeout=60
    )
    assert done.returncode == 2 and b"in use" in done.stderr, done.stderr

    # serve killed outright: its worker gets the parent-death signal and exits too.
    os.kill(serve.pid, signal.SIGKILL)
    serve.wait(10)
    wait_for("the orphaned worker to exit", lambda: not any(alive(p) for p in tree), 30)
    # The kernel released the lock with the process: the restore goes through now.
    done = subprocess.run(
        [*cli, "restore", str(archive), "--force"], env=env, capture_output=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    assert users(Settings(data_dir=data)).keys() >= {"admin"}


def test_db_sweep_purges_idempotency_keys_past_their_retention(
    env: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from datetime import UTC, datetime, timedelta

    from roadload_service.api.idempotency import KEY_TTL
    from roadload_service.api.models import IdempotencyKey

    run_ok(["db", "upgrade", "--seed"], capsys)
    engine = create_db_engine(settings_now())
    now = datetime.now(UTC)
    try:
        with session_factory(engine)() as session:
            admin = session.scalar(select(User).where(User.username == "admin"))
            assert admin is not None
            for key, age in (("old", KEY_TTL + timedelta(minutes=1)), ("young", timedelta(0))):
                session.add(
                    IdempotencyKey(
                        user_id=admin.id,
                        key=key,
                        route="POST /api/v1/vehicles",
                        fingerprint="0" * 64,
                        status_code=201,
                        created_at=now - age,
                    )
                )
            session.commit()
        out = run_ok(["db", "sweep"], capsys)
        assert "1 idempotency_keys" in out.splitlines()[0], out
        with session_factory(engine)() as session:
            assert set(session.scalars(select(IdempotencyKey.key))) == {"young"}
    finally:
        engine.dispose()


@pytest.mark.slow
def test_serve_creates_private_files_and_directories(tmp_path: Path, procs: Procs) -> None:
    # Issue 10: roadload.db (password and key hashes), the broker and uploads were
    # world-readable. A data directory an older version left 0755 is tightened too.
    import stat

    import httpx

    data = tmp_path / "data"
    data.mkdir(mode=0o755)
    os.chmod(data, 0o755)
    cache = os.environ.get("NUMBA_CACHE_DIR") or str(tmp_path / "numba")
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    log = tmp_path / "serve.log"
    serve = _start_serve(
        procs, data, log, port, NUMBA_CACHE_DIR=cache, ROADLOAD_ADMIN_PASSWORD=ADMIN_PASSWORD
    )
    wait_for("the celery worker", lambda: _celery_child(serve.pid), 60)
    status, body = http(
        "POST", base + "/api/v1/auth/token", {"username": "admin", "password": ADMIN_PASSWORD}
    )
    assert status == 200, status
    content = b"t,a\ns,g\n" + b"".join(f"{k / 100},1\n".encode() for k in range(40))
    with httpx.Client(base_url=base, timeout=30) as client:
        response = client.post(
            "/api/v1/measurements",
            files={"file": ("drive.csv", content, "application/octet-stream")},
            data={"metadata": "{}"},
            headers={"Authorization": f"Bearer {body['access_token']}"},
        )
    assert response.status_code == 201, response.text
    # The broker's file appears with the worker's first poll of its queue (kombu creates it
    # on connecting), which may come after the upload's answer.
    wait_for("the broker file", lambda: (data / "broker.sqlite").exists(), 60)
    _stop_serve(serve, signal.SIGTERM, procs, log)

    entries = [data, *data.rglob("*")]
    names = {p.relative_to(data).as_posix() for p in entries}
    assert {"roadload.db", "broker.sqlite", "measurements"} <= names, names
    readable = {
        p.relative_to(data).as_posix(): oct(stat.S_IMODE(p.stat().st_mode))
        for p in entries
        if stat.S_IMODE(p.stat().st_mode) & 0o077
    }
    assert readable == {}, readable
    assert stat.S_IMODE(data.stat().st_mode) == 0o700
    uploads = [p for p in (data / "measurements").iterdir() if p.is_file()]
    assert uploads and all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in uploads)
