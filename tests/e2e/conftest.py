"""Fixtures of the end-to-end tests: a whole roadload service as subprocesses.

Two setups, as ARCHITECTURE.md describes them:

* ``embedded``: a SQLite app database, kombu's ``sqla+sqlite`` transport on a separate SQLite
  file as broker, and a data directory, all under the test's tmp directory;
* ``production``: a PostgreSQL database of its own (created here, dropped afterwards) and a
  private ``redis-server`` on a free port, so nothing touches the shared Redis on 6379.

For each, the database is migrated and seeded with ``roadload db upgrade --seed``, then
``roadload api`` and ``roadload worker`` run as subprocesses, each in a process group of its own
that the finalizer stops (SIGTERM, then SIGKILL of that group only). Every wait is bounded.

When PostgreSQL or redis-server is missing the production setup is skipped, or fails when
``ROADLOAD_REQUIRE_SERVICES=1`` (CI).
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
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest

SETUPS = ["embedded", "production"]
POSTGRES_URL = os.environ.get(
    "ROADLOAD_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
ADMIN_PASSWORD = "e2e correct horse battery staple"
ROADLOAD_VARS = (
    "ROADLOAD_DATA_DIR",
    "ROADLOAD_DATABASE_URL",
    "ROADLOAD_BROKER_URL",
    "ROADLOAD_ADMIN_PASSWORD",
    "ROADLOAD_SECRET_KEY",
)
START_TIMEOUT_S = 90.0
NUMBA_CACHE_DIR = Path(
    os.environ.get("NUMBA_CACHE_DIR") or Path(tempfile.gettempdir()) / "roadload-test-numba-cache"
)
"""Numba's cache for the worker, kept between runs (the same one as the worker tests): a cold
cache costs a fresh worker about ten seconds of compilation."""


def require(problem: str) -> None:
    """Skip for ``problem``, or fail when ``ROADLOAD_REQUIRE_SERVICES=1``."""
    if os.environ.get("ROADLOAD_REQUIRE_SERVICES") == "1":
        pytest.fail(f"{problem} (ROADLOAD_REQUIRE_SERVICES=1)")
    pytest.skip(problem)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def roadload_exe() -> list[str]:
    exe = shutil.which("roadload")
    return [exe] if exe else [sys.executable, "-m", "roadload_cli.main"]


def wait_for(what: str, check: Callable[[], Any], timeout_s: float, interval_s: float = 0.1) -> Any:
    """Return ``check()``'s first truthy value; fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = check()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(interval_s)


class Process:
    """A subprocess in a session (process group) of its own, its output in ``log``."""

    def __init__(self, argv: list[str], env: dict[str, str], log: Path) -> None:
        self.log = log
        with log.open("ab") as fh:
            self.process = subprocess.Popen(
                argv,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=fh,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )

    def text(self) -> str:
        try:
            return self.log.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def tail(self, chars: int = 4000) -> str:
        return f"--- {self.log.name} ---\n{self.text()[-chars:]}"

    def running(self) -> bool:
        return self.process.poll() is None

    def stop(self, timeout_s: float = 15.0) -> None:
        """SIGTERM the process (a warm shutdown), then SIGKILL its group if still there."""
        if self.process.poll() is None:
            try:
                self.process.terminate()
                self.process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                pass
        try:
            # Our own child's group only: it and any pool processes it started.
            os.killpg(self.process.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass


def start_redis(root: Path) -> tuple[Process, int]:
    exe = shutil.which("redis-server")
    if exe is None:
        require("redis-server not installed")
    assert exe is not None
    port = free_port()
    argv = [exe, "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no"]
    server = Process([*argv, "--daemonize", "no"], dict(os.environ), root / "redis.log")
    import redis

    def ping() -> bool:
        if not server.running():
            return True
        try:
            return bool(redis.Redis(port=port, socket_timeout=1).ping())
        except redis.RedisError:
            return False

    try:
        wait_for("redis-server", ping, 10, 0.05)
    except AssertionError:
        server.stop()
        require(f"private redis-server on port {port} did not start")
    if not server.running():
        server.stop()
        require(f"private redis-server on port {port} exited:\n{server.tail()}")
    return server, port


class FreshPostgres:
    """A new, empty PostgreSQL database, dropped by `drop`."""

    def __init__(self) -> None:
        import psycopg
        from sqlalchemy.engine import make_url

        base = make_url(POSTGRES_URL)
        self.name = f"rl_e2e_{uuid.uuid4().hex[:12]}"
        self._conninfo = base.set(drivername="postgresql").render_as_string(hide_password=False)
        try:
            with psycopg.connect(self._conninfo, autocommit=True, connect_timeout=3) as conn:
                conn.execute(f'CREATE DATABASE "{self.name}"')
        except psycopg.Error as exc:
            require(f"PostgreSQL at {POSTGRES_URL} unusable: {type(exc).__name__}: {exc}")
        self.url = base.set(database=self.name).render_as_string(hide_password=False)

    def drop(self) -> None:
        import psycopg

        with psycopg.connect(self._conninfo, autocommit=True, connect_timeout=3) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{self.name}" WITH (FORCE)')


@dataclass
class Stack:
    """A running service: API and worker subprocesses on one database and broker."""

    name: str
    base_url: str
    env: dict[str, str]
    api: Process
    worker: Process

    def logs(self) -> str:
        return f"{self.api.tail()}\n{self.worker.tail()}"

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.base_url, timeout=30.0)


class Launch:
    """What `launch` started: the stack, and how to tear it down (`close`)."""

    def __init__(self) -> None:
        self.started: list[Process] = []
        self.cleanups: list[Callable[[], None]] = []
        self.stack: Stack | None = None

    def close(self) -> None:
        # The worker first (it may still write to the database), then the API, then Redis.
        for proc in reversed(self.started):
            proc.stop()
        for cleanup in self.cleanups:
            cleanup()


def seeded_embedded_env(root: Path, **settings: str) -> dict[str, str]:
    """Return the environment of an embedded setup under ``root``, migrated and seeded.

    SQLite in ``root/data`` (the data directory), the broker in ``root/broker.sqlite``, the
    test admin password and ``settings`` (``ROADLOAD_*`` names); no other ``ROADLOAD_*``
    variable of this process leaks in.
    """
    data = root / "data"
    data.mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROADLOAD_")}
    env.update(
        ROADLOAD_DATA_DIR=str(data),
        ROADLOAD_DATABASE_URL=f"sqlite:///{data / 'roadload.db'}",
        ROADLOAD_BROKER_URL=f"sqla+sqlite:///{root / 'broker.sqlite'}",
        ROADLOAD_ADMIN_PASSWORD=ADMIN_PASSWORD,
        NUMBA_CACHE_DIR=str(NUMBA_CACHE_DIR),
        PYTHONUNBUFFERED="1",
        **settings,
    )
    migrate_and_seed(env)
    return env


def migrate_and_seed(env: dict[str, str]) -> str:
    """Run ``roadload db upgrade --seed`` in ``env``; return what it printed (fails if it did)."""
    done = subprocess.run(
        [*roadload_exe(), "db", "upgrade", "--seed"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout


def api_process(env: dict[str, str], port: int, log: Path) -> Process:
    """Start ``roadload api`` on ``port`` (not waiting for it)."""
    return Process([*roadload_exe(), "api", "--host", "127.0.0.1", "--port", str(port)], env, log)


def wait_api(api: Process, base_url: str) -> None:
    """Wait until the API at ``base_url`` answers /healthz (fails if the process died)."""

    def api_up() -> bool:
        assert api.running(), api.tail()
        try:
            return httpx.get(base_url + "/healthz", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    wait_for("the API's /healthz", api_up, START_TIMEOUT_S)


def launch(
    setup: str,
    root: Path,
    launched: Launch,
    *,
    api_env: dict[str, str] | None = None,
    worker_env: dict[str, str] | None = None,
    concurrency: int = 2,
) -> Stack:
    """Migrate and seed ``setup`` under ``root``, start the API and a worker; return the stack.

    Whatever is started is registered on ``launched`` (close it in a ``finally``), also when
    this raises. ``api_env`` and ``worker_env`` are added to the environment of one process.
    """
    data = root / "data"
    env = {k: v for k, v in os.environ.items() if k not in ROADLOAD_VARS}
    env.update(
        ROADLOAD_DATA_DIR=str(data),
        ROADLOAD_ADMIN_PASSWORD=ADMIN_PASSWORD,
        NUMBA_CACHE_DIR=str(NUMBA_CACHE_DIR),
        PYTHONUNBUFFERED="1",
    )
    if setup == "embedded":
        env["ROADLOAD_DATABASE_URL"] = f"sqlite:///{data / 'roadload.db'}"
        env["ROADLOAD_BROKER_URL"] = f"sqla+sqlite:///{root / 'broker.sqlite'}"
    else:
        database = FreshPostgres()
        launched.cleanups.append(database.drop)
        redis_server, redis_port = start_redis(root)
        launched.started.append(redis_server)
        env["ROADLOAD_DATABASE_URL"] = database.url
        env["ROADLOAD_BROKER_URL"] = f"redis://127.0.0.1:{redis_port}/0"
    data.mkdir(parents=True, exist_ok=True)
    printed = migrate_and_seed(env)
    assert "admin user created" in printed, printed

    port = free_port()
    base = f"http://127.0.0.1:{port}"
    api = api_process({**env, **(api_env or {})}, port, root / "api.log")
    launched.started.append(api)
    worker = Process(
        [*roadload_exe(), "worker", "--concurrency", str(concurrency)],
        {**env, **(worker_env or {})},
        root / "worker.log",
    )
    launched.started.append(worker)

    def worker_ready() -> bool:
        assert worker.running(), worker.tail()
        return " ready." in worker.text()

    wait_api(api, base)
    wait_for("the worker to be ready", worker_ready, START_TIMEOUT_S)
    launched.stack = Stack(setup, base, env, api, worker)
    return launched.stack


@pytest.fixture(scope="module", params=SETUPS)
def stack(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Stack]:
    """Migrate and seed one setup, start the API and a concurrency-2 worker; stop them after."""
    launched = Launch()
    try:
        yield launch(request.param, tmp_path_factory.mktemp(f"e2e-{request.param}"), launched)
    finally:
        launched.close()
