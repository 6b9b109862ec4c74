"""Fixtures of the worker tests: real databases, real brokers, real worker subprocesses.

Two setups, as ARCHITECTURE.md describes them:

* ``embedded``: a SQLite file for the app and kombu's ``sqla+sqlite`` transport on a separate
  SQLite file as broker;
* ``production``: a PostgreSQL schema of its own and a private ``redis-server`` on a free port
  (started here, stopped afterwards), so nothing touches the shared Redis on 6379.

Workers are ``celery -A roadload_worker.app worker --pool prefork`` subprocesses in their own
process group, always stopped by the fixtures' finalizers. Each worker can be given a broker of
its own (``Setup.broker(name)``), so two workers of one test module never take each other's
tasks.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from roadload_service.auth.models import User
from roadload_service.db import create_db_engine, session_factory
from roadload_service.migrations import upgrade
from roadload_service.seed import ADMIN_USERNAME, seed
from roadload_service.settings import Settings
from tests.service.conftest import FreshDatabase

SETUPS = ["embedded", "production"]
WORKER_READY_TIMEOUT_S = 90.0
NUMBA_CACHE_DIR = Path(
    os.environ.get("NUMBA_CACHE_DIR") or Path(tempfile.gettempdir()) / "roadload-test-numba-cache"
)
"""Numba's cache for the worker subprocesses, kept between runs: compiling the kernels costs a
fresh worker about ten seconds, loading them well under one."""


def _require(problem: str) -> None:
    if os.environ.get("ROADLOAD_REQUIRE_SERVICES") == "1":
        pytest.fail(f"{problem} (ROADLOAD_REQUIRE_SERVICES=1)")
    pytest.skip(problem)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class PrivateRedis:
    """A redis-server subprocess on a free port, without persistence."""

    port: int
    process: subprocess.Popen[bytes]

    def url(self, db: int) -> str:
        return f"redis://127.0.0.1:{self.port}/{db}"

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=10)


@pytest.fixture(scope="session")
def private_redis() -> Iterator[PrivateRedis]:
    """A private Redis for the production setup."""
    exe = shutil.which("redis-server")
    if exe is None:
        _require("redis-server not installed")
    assert exe is not None
    port = _free_port()
    proc = subprocess.Popen(
        [
            exe,
            "--port",
            str(port),
            "--bind",
            "127.0.0.1",
            "--save",
            "",
            "--appendonly",
            "no",
            "--daemonize",
            "no",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    server = PrivateRedis(port, proc)
    import redis

    deadline = time.monotonic() + 10
    while True:
        try:
            if redis.Redis(port=port, socket_timeout=1).ping():
                break
        except redis.RedisError:
            pass
        if time.monotonic() > deadline or proc.poll() is not None:
            server.stop()
            _require(f"private redis-server on port {port} did not start")
        time.sleep(0.05)
    yield server
    server.stop()


@dataclass
class Setup:
    """One database + broker setup, migrated and seeded."""

    name: str
    settings: Settings
    sessions: sessionmaker[Session]
    owner_id: int
    _broker: Callable[[str], str]
    env: dict[str, str] = field(default_factory=dict)

    def broker(self, name: str) -> str:
        """Return the URL of a broker of its own called ``name`` (e.g. ``"lost"``)."""
        return self._broker(name)

    def with_broker(self, name: str) -> Settings:
        """Return the settings with the broker ``name`` instead of the main one."""
        return self.settings.model_copy(update={"broker_url": self.broker(name)})


@pytest.fixture(scope="session", params=SETUPS)
def setup(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Setup]:
    """A migrated, seeded database and a broker of one setup."""
    root = tmp_path_factory.mktemp(f"worker-{request.param}")
    if request.param == "embedded":
        settings = Settings(data_dir=root / "data")

        def broker(name: str) -> str:
            return f"sqla+sqlite:///{settings.data_dir / (name + '-broker.sqlite')}"

        fresh = None
    else:
        fresh = FreshDatabase("postgresql", root)
        base = fresh.settings()  # skips (or fails in CI) when PostgreSQL is unreachable
        redis_server: PrivateRedis = request.getfixturevalue("private_redis")
        dbs: dict[str, int] = {}

        def broker(name: str) -> str:
            return redis_server.url(dbs.setdefault(name, 1 + len(dbs)))

        settings = base.model_copy(update={"broker_url": redis_server.url(0)})
    upgrade(settings)
    engine = create_db_engine(settings)
    sessions = session_factory(engine)
    with sessions() as session:
        seed(session, settings)
        owner = session.scalar(select(User.id).where(User.username == ADMIN_USERNAME))
    assert owner is not None
    yield Setup(request.param, settings, sessions, owner, broker)
    engine.dispose()
    if fresh is not None:
        fresh.cleanup()


class Worker:
    """A celery worker subprocess; `stop` ends its whole process group."""

    def __init__(self, settings: Settings, concurrency: int, log: Path, env: dict[str, str]):
        self.log = log
        full_env = dict(os.environ)
        full_env.update(
            ROADLOAD_DATA_DIR=str(settings.data_dir),
            ROADLOAD_DATABASE_URL=settings.database_url,
            ROADLOAD_BROKER_URL=settings.broker_url,
            # The reaper is driven by the tests unless a test asks for the timer.
            ROADLOAD_REAPER_INTERVAL_S="0",
            ROADLOAD_EMBEDDED_NICE="0",
            PYTHONUNBUFFERED="1",
        )
        # One numba cache for every worker of the session: a cold cache would cost each
        # worker seconds of compilation (the data directories are fresh).
        full_env.setdefault("NUMBA_CACHE_DIR", str(NUMBA_CACHE_DIR))
        full_env.update(env)
        self._fh = log.open("wb")
        self.process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "celery",
                "-A",
                "roadload_worker.app",
                "worker",
                "--pool",
                "prefork",
                "--concurrency",
                str(concurrency),
                "--loglevel",
                "INFO",
                "--hostname",
                f"test-{log.stem}@%h",
                "--without-gossip",
                "--without-mingle",
                "--without-heartbeat",
            ],
            env=full_env,
            stdout=self._fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def wait_ready(self, timeout_s: float = WORKER_READY_TIMEOUT_S) -> float:
        """Wait until the worker logs "ready"; return the seconds it took."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            if " ready." in self.text():
                return time.monotonic() - t0
            if self.process.poll() is not None:
                raise AssertionError(f"worker exited early:\n{self.text()[-4000:]}")
            time.sleep(0.05)
        self.stop()
        raise AssertionError(f"worker not ready in {timeout_s} s:\n{self.text()[-4000:]}")

    def stop(self) -> None:
        if self.process.poll() is None:
            # A warm shutdown of the main process (it stops its pool); on the SQL transport it
            # takes several seconds to notice the signal, hence the generous wait.
            self.process.terminate()
            try:
                self.process.wait(timeout=12)
            except subprocess.TimeoutExpired:
                # Our own child's group only: the worker and its pool processes.
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout=10)
        try:
            os.killpg(self.process.pid, signal.SIGKILL)  # stray pool processes, if any
        except (ProcessLookupError, PermissionError):
            pass
        self._fh.close()


@pytest.fixture
def start_worker(tmp_path: Path) -> Iterator[Callable[..., Worker]]:
    """Factory of worker subprocesses, all stopped after the test."""
    workers: list[Worker] = []

    def start(settings: Settings, concurrency: int = 2, **env: Any) -> Worker:
        worker = Worker(
            settings,
            concurrency,
            tmp_path / f"worker{len(workers)}.log",
            {k: str(v) for k, v in env.items()},
        )
        workers.append(worker)
        worker.wait_ready()
        return worker

    yield start
    for worker in workers:
        worker.stop()
