"""The service commands of the ``roadload`` console script (db, admin, backup, api, serve...).

`register` adds them to the script's parser. The service, worker, uvicorn and Celery are
imported only inside the command functions, so the numerical commands never load them
(ARCHITECTURE.md: ``roadload_cli`` imports the service only inside those commands).

``roadload serve`` is the embedded default: the API in this process (uvicorn), SQLite files
under one data directory, and one supervised Celery worker subprocess. ``roadload api`` and
``roadload worker`` are the production processes (PostgreSQL and Redis; see
docker-compose.yml).
"""

from __future__ import annotations

import argparse
import functools
import getpass
import importlib.util
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, NoReturn, TypeVar, cast

from roadload_cli.parsing import CliError, Parser, non_negative_int, positive_int

if TYPE_CHECKING:  # for annotations only; imported for real inside the commands
    from roadload_service.seed import SeedReport
    from roadload_service.settings import Settings

API_FACTORY = "roadload_service.app:create_app"
WORKER_APP = "roadload_worker.app"
WORKER_NICE = 10
"""How much lower than the API the embedded worker runs (``nice`` increment), so the dashboard
stays responsive while a campaign occupies every core."""

SERVE_DB_NAME = "roadload.db"
SERVE_BROKER_NAME = "broker.sqlite"
NUMBA_CACHE_DIRNAME = "numba-cache"  # the same name as roadload_service.backup (not imported here)
METRICS_DIRNAME = "metrics"  # the same name as roadload_service.backup (not imported here)
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

log = logging.getLogger("roadload.serve")

_Command = TypeVar("_Command", bound=Callable[..., Any])

PRIVATE_UMASK = 0o077
"""The umask of every service command (roadload_service.filemodes.UMASK, not imported here)."""


def _private_files(command: _Command) -> _Command:
    """Run ``command`` with the umask `PRIVATE_UMASK`: files 0600, directories 0700.

    The database holds password and key hashes and the data directory holds uploads and
    results; set before anything is created, the umask covers every file the command, its
    libraries and its child processes (the worker, uvicorn's processes) write.
    """

    @functools.wraps(command)
    def run(args: argparse.Namespace) -> Any:
        previous = os.umask(PRIVATE_UMASK)
        try:
            return command(args)
        finally:
            os.umask(previous)  # for callers in the same process (tests)

    return cast(_Command, run)


# -- shared helpers ---------------------------------------------------------------------------
def _settings() -> Settings:
    """Return the settings of the environment, read afresh (the commands may have set it)."""
    from pydantic import ValidationError

    from roadload_service.settings import get_settings

    get_settings.cache_clear()
    try:
        return get_settings()
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(x) for x in first.get("loc", ())) or "settings"
        raise CliError(f"ROADLOAD_{where.upper()}: {first.get('msg', 'invalid')}") from None


def _safe_url(url: str) -> str:
    from sqlalchemy.engine import make_url

    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # not a SQLAlchemy URL (a broker's): show only its scheme
        return url.split("://", 1)[0] + "://..."


def _database_errors() -> tuple[type[BaseException], ...]:
    from alembic.util import CommandError
    from sqlalchemy.exc import SQLAlchemyError

    return (SQLAlchemyError, CommandError)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _require_migrated(settings: Settings) -> None:
    from roadload_service.migrations import current_revision

    if current_revision(settings) is None:
        raise CliError(
            f"database {_safe_url(settings.database_url)} is not migrated: run "
            "`roadload db upgrade` first"
        )


def migrate_and_seed(settings: Settings, *, seed_data: bool = True) -> SeedReport | None:
    """Migrate the database of ``settings`` to head and, if asked, seed it (both idempotent).

    Returns
    -------
    SeedReport or None
        What the seed created; None when ``seed_data`` is false.
    """
    from roadload_service.migrations import upgrade

    upgrade(settings)
    return _seed(settings) if seed_data else None


def _seed(settings: Settings) -> SeedReport:
    from roadload_service.db import create_db_engine, session_factory
    from roadload_service.seed import seed

    engine = create_db_engine(settings)
    try:
        with session_factory(engine)() as session:
            return seed(session, settings)
    finally:
        engine.dispose()


def _print_seed(report: SeedReport | None) -> None:
    if report is None:
        return
    if report.admin_password is not None:
        # Shown exactly once: only its hash is stored.
        print(f"admin password (shown once, store it now): {report.admin_password}", flush=True)
    elif report.admin_created:
        print("admin user created with the password of ROADLOAD_ADMIN_PASSWORD", flush=True)


def _check_module(name: str, what: str) -> None:
    try:
        found = importlib.util.find_spec(name)
    except ModuleNotFoundError:
        found = None
    if found is None:
        raise CliError(f"{what} is not installed (module {name} not found)")


def default_workers() -> int:
    """Return the number of cores this process may run on (the default of ``--workers``)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


# -- db ---------------------------------------------------------------------------------------
@_private_files
def _cmd_db_upgrade(args: argparse.Namespace) -> int:
    from roadload_service.migrations import current_revision, upgrade

    settings = _settings()
    try:
        before = current_revision(settings)
        upgrade(settings, args.revision)
        after = current_revision(settings)
        report = _seed(settings) if args.seed else None
    except _database_errors() as exc:
        raise CliError(f"migration failed: {_one_line(exc)}") from None
    print(f"database {_safe_url(settings.database_url)}: revision {before or 'empty'} -> {after}")
    if report is not None:
        created = [
            *report.dataset_versions,
            *(["default vehicle"] if report.vehicle_created else []),
        ]
        print(f"seed: created {', '.join(created) if created else 'nothing (already seeded)'}")
    _print_seed(report)
    return 0


@_private_files
def _cmd_db_downgrade(args: argparse.Namespace) -> int:
    from roadload_service.migrations import current_revision, downgrade

    settings = _settings()
    try:
        before = current_revision(settings)
        downgrade(settings, args.revision)
        after = current_revision(settings)
    except _database_errors() as exc:
        raise CliError(f"migration failed: {_one_line(exc)}") from None
    print(
        f"database {_safe_url(settings.database_url)}: revision {before or 'empty'} -> "
        f"{after or 'empty'}"
    )
    return 0


@_private_files
def _cmd_db_seed(args: argparse.Namespace) -> int:
    settings = _settings()
    try:
        _require_migrated(settings)
        report = _seed(settings)
    except _database_errors() as exc:
        raise CliError(f"seed failed: {_one_line(exc)}") from None
    _print_seed(report)
    return 0


@_private_files
def _cmd_db_sweep(args: argparse.Namespace) -> int:
    settings = _settings()
    try:
        _require_migrated(settings)
        from roadload_service.db import create_db_engine, session_factory
        from roadload_service.sweeper import purge_expired_rows, sweep_orphans

        engine = create_db_engine(settings)
        try:
            factory = session_factory(engine)
            # The rows first, so they can be reported (sweep_orphans purges them too).
            purged = purge_expired_rows(factory)
            report = sweep_orphans(factory, settings, min_age_s=args.min_age_s)
        finally:
            engine.dispose()
    except _database_errors() as exc:
        raise CliError(f"sweep failed: {_one_line(exc)}") from None
    print("purged: " + ", ".join(f"{n} {what}" for what, n in purged.items()))
    print("removed: " + ", ".join(f"{n} {what}" for what, n in report.items()))
    return 0


# -- admin ------------------------------------------------------------------------------------
def _read_password(from_stdin: bool) -> tuple[str, bool]:
    """Return (password, generated)."""
    if not from_stdin:
        from roadload_service.security import generate_password

        return generate_password(), True
    if sys.stdin.isatty():
        password = getpass.getpass("password: ")
    else:
        # One line: `printf '%s\n' "$PW" | roadload admin create-user ...` or a here-string.
        password = sys.stdin.readline().rstrip("\r\n")
    if not password:
        raise CliError("--password-stdin: no password on standard input")
    return password, False


@_private_files
def _cmd_admin_create_user(args: argparse.Namespace) -> int:
    from roadload_service.db import create_db_engine, session_factory
    from roadload_service.ops import create_user

    settings = _settings()
    password, generated = _read_password(args.password_stdin)
    try:
        _require_migrated(settings)
        engine = create_db_engine(settings)
        try:
            with session_factory(engine)() as session:
                user = create_user(session, args.username, args.role, password)
        finally:
            engine.dispose()
    except _database_errors() as exc:
        raise CliError(f"database error: {_one_line(exc)}") from None
    print(f"created user {user.username!r} (id {user.id}, role {user.role})")
    if generated:
        print(f"password (shown once, store it now): {password}")
    return 0


# -- backup / restore -------------------------------------------------------------------------
@_private_files
def _cmd_backup(args: argparse.Namespace) -> int:
    from roadload_service.backup import backup

    settings = _settings()
    out = Path(args.out)
    if not out.name.endswith((".tar.gz", ".tgz")):
        raise CliError(f"--out {out}: the file name must end in .tar.gz")
    try:
        report = backup(settings, out)
    except _database_errors() as exc:
        raise CliError(f"backup failed: {_one_line(exc)}") from None
    print(
        f"wrote {report.path}: {report.backend} database (revision {report.revision or 'none'}), "
        f"{report.data_files} data files, {report.size_bytes} bytes"
    )
    return 0


@_private_files
def _cmd_restore(args: argparse.Namespace) -> int:
    from roadload_service.restore import restore

    settings = _settings()
    try:
        report = restore(settings, Path(args.archive), force=args.force)
    except _database_errors() as exc:
        raise CliError(f"restore failed: {_one_line(exc)}") from None
    print(
        f"restored the backup of {report.created_at}: {report.backend} database (revision "
        f"{report.revision or 'none'}), {report.data_files} data files"
        + (" (replaced the previous content)" if report.replaced else "")
    )
    print("run `roadload db upgrade` if this roadload is newer than the one that made it")
    return 0


# -- api --------------------------------------------------------------------------------------
def _exit_cleanly(signum: int, frame: FrameType | None) -> None:
    sys.exit(0)


@_private_files
def _cmd_api(args: argparse.Namespace) -> int:
    import uvicorn

    _check_module(API_FACTORY.partition(":")[0], "the API")
    settings = _settings()
    if args.migrate:
        try:
            _print_seed(migrate_and_seed(settings))
        except _database_errors() as exc:
            raise CliError(f"migration failed: {_one_line(exc)}") from None
    # uvicorn shuts down gracefully on SIGTERM and then re-raises it; ending with exit code 0
    # instead of "killed by SIGTERM" tells a supervisor (compose, systemd) the stop was clean.
    signal.signal(signal.SIGTERM, _exit_cleanly)
    # Production: migrations are a separate, one-shot step (`roadload db upgrade`), so several
    # API replicas never race to migrate; --migrate is for single-machine setups.
    # --processes N > 1: uvicorn's supervisor binds the socket once and runs N processes that
    # accept from it, restarting one that dies. Each process has its own connection pool and
    # threads; what they share (rate buckets, revoked tokens, idempotency keys, the signing
    # key) lives in the database or the data directory, so any process may answer any request.
    # Python runs one thread of a process at a time, so processes are what use more cores.
    uvicorn.run(
        API_FACTORY,
        factory=True,
        host=args.host,
        port=args.port,
        workers=args.processes,
        log_level=args.log_level,
        **proxy_options(args.forwarded_allow_ips),
    )
    return 0


def proxy_options(trusted: Sequence[str]) -> dict[str, Any]:
    """Return uvicorn's options trusting the ``X-Forwarded-*`` headers of ``trusted`` only.

    Parameters
    ----------
    trusted : sequence of str
        Addresses or networks of the reverse proxies in front of the API (``--forwarded-allow-
        ips``); empty: none.

    Returns
    -------
    dict
        ``proxy_headers`` and ``forwarded_allow_ips`` for `uvicorn.Config` / `uvicorn.run`.
        With no proxy named, uvicorn's proxy-header middleware is not installed at all: left to
        its defaults, uvicorn trusts 127.0.0.1 and whatever ``FORWARDED_ALLOW_IPS`` says, so any
        local client (or, through that variable, anyone) could pick the address the sign-in
        limit counts against by sending ``X-Forwarded-For``.
    """
    return {"proxy_headers": bool(trusted), "forwarded_allow_ips": list(trusted)}


# -- worker -----------------------------------------------------------------------------------
def celery_worker_args(
    concurrency: int, loglevel: str, *, embedded: bool = False, hostname: str | None = None
) -> list[str]:
    """Return the arguments of ``python -m celery`` that start a roadload worker.

    Parameters
    ----------
    concurrency : int
        Pool processes.
    loglevel : str
        Celery's log level.
    embedded : bool
        For ``roadload serve``: one worker on a local broker, so there are no neighbours to
        synchronise with at start-up (mingle) or to gossip with.
    hostname : str, optional
        Celery node name (``-n``).
    """
    argv = [
        "-A",
        WORKER_APP,
        "worker",
        # prefork: the campaign kernels are CPU-bound, so each task needs its own process.
        "--pool",
        "prefork",
        "--concurrency",
        str(concurrency),
        "--loglevel",
        loglevel,
    ]
    if hostname:
        argv += ["--hostname", hostname]
    if embedded:
        argv += ["--without-mingle", "--without-gossip"]
    return argv


def _embedded_nice() -> int:
    """Return the niceness of the embedded worker (``ROADLOAD_EMBEDDED_NICE`` if set)."""
    try:
        return max(0, min(19, int(os.environ.get("ROADLOAD_EMBEDDED_NICE", WORKER_NICE))))
    except ValueError:
        raise CliError("ROADLOAD_EMBEDDED_NICE: not a whole number") from None


def _worker_environment(env: dict[str, str], data_dir: Path) -> dict[str, str]:
    out = dict(env)
    # A writable, persistent kernel cache: a fresh worker then loads compiled kernels instead of
    # recompiling them for seconds.
    out.setdefault("NUMBA_CACHE_DIR", str(data_dir / NUMBA_CACHE_DIRNAME))
    # One BLAS/OpenMP thread per pool process: the parallelism is the pool's.
    for var in _THREAD_VARS:
        out.setdefault(var, "1")
    return out


def _set_parent_death_signal(sig: int) -> None:
    """Ask Linux to send ``sig`` to this process when its parent dies (best effort)."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, sig, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def exec_worker(argv: Sequence[str]) -> None:
    """Entry of the embedded worker subprocess: lower the priority, then become Celery.

    ``argv`` is ``[nice, parent_pid, *celery_args]``. Run as ``python -c`` by `WorkerSupervisor`
    instead of a ``preexec_fn``, which is unsafe in a process with threads (the server's).
    """
    nice, parent, *celery_args = argv
    try:
        os.nice(int(nice))
    except OSError:
        pass  # a priority that cannot be lowered is not a reason to refuse to work
    # If `roadload serve` is killed outright (SIGKILL), its worker must not outlive it.
    _set_parent_death_signal(signal.SIGTERM)
    if os.getppid() != int(parent):  # the parent died before the line above took effect
        sys.exit(1)
    os.execv(sys.executable, [sys.executable, "-m", "celery", *celery_args])


@_private_files
def _cmd_worker(args: argparse.Namespace) -> NoReturn:
    _check_module(WORKER_APP, "the worker")
    settings = _settings()
    env = _worker_environment(dict(os.environ), settings.data_dir)
    if args.nice:
        try:
            os.nice(args.nice)
        except OSError as exc:
            raise CliError(f"--nice {args.nice}: {exc.strerror}") from None
    argv = [sys.executable, "-m", "celery", *celery_worker_args(args.concurrency, args.loglevel)]
    sys.stdout.flush()
    sys.stderr.flush()
    # exec, not a child: in a container Celery becomes the process that receives SIGTERM and
    # does its warm shutdown, with nothing in between to forward signals.
    os.execve(argv[0], argv, env)


# -- serve ------------------------------------------------------------------------------------
class WorkerSupervisor:
    """Run one Celery worker subprocess, restart it when it dies, stop it on request.

    The subprocess gets a session (and process group) of its own: a Ctrl-C in the terminal
    reaches only the server, which then stops the worker in order (warm shutdown first), and
    the pool processes left behind by a crashed worker can be killed as a group.

    Parameters
    ----------
    argv : list of str
        The worker's command line.
    env : dict
        Its environment.
    restart_delay_s, max_restart_delay_s : float
        First wait before a restart, doubled after each quick crash up to the maximum.
    healthy_after_s : float
        A worker that ran at least this long is healthy: the wait is reset.
    stop_timeout_s : float
        How long a warm shutdown may take before the worker is killed.
    """

    def __init__(
        self,
        argv: list[str],
        env: dict[str, str],
        *,
        restart_delay_s: float = 1.0,
        max_restart_delay_s: float = 30.0,
        healthy_after_s: float = 60.0,
        stop_timeout_s: float = 10.0,
    ) -> None:
        self.argv = argv
        self.env = env
        self.restart_delay_s = restart_delay_s
        self.max_restart_delay_s = max_restart_delay_s
        self.healthy_after_s = healthy_after_s
        self.stop_timeout_s = stop_timeout_s
        self.restarts = 0
        self._stop = threading.Event()
        self._force = threading.Event()
        self._lock = threading.Lock()
        self._proc: subprocess.Popen[bytes] | None = None
        self._thread: threading.Thread | None = None

    @property
    def pid(self) -> int | None:
        """Process id of the running worker, None between restarts."""
        with self._lock:
            proc = self._proc
        return proc.pid if proc is not None and proc.poll() is None else None

    @property
    def stopping(self) -> bool:
        """Whether `stop` (or `force`) was called."""
        return self._stop.is_set()

    def start(self) -> None:
        """Start the worker and its supervising thread."""
        # The thread that starts the worker must live as long as it: the parent-death signal
        # of Linux follows the creating thread, not the process.
        self._thread = threading.Thread(target=self._run, name="roadload-worker", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the worker (warm shutdown, then kill after `stop_timeout_s`) and wait for it."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(self.stop_timeout_s + 10.0)

    def force(self) -> None:
        """Kill the worker now instead of waiting for its warm shutdown (a second Ctrl-C)."""
        self._force.set()
        self._stop.set()

    def _spawn(self) -> subprocess.Popen[bytes]:
        return subprocess.Popen(
            self.argv, env=self.env, stdin=subprocess.DEVNULL, start_new_session=True
        )

    def _run(self) -> None:
        delay = self.restart_delay_s
        while not self._stop.is_set():
            started = time.monotonic()
            try:
                proc = self._spawn()
            except OSError as exc:
                log.error("could not start the worker: %s", exc)
            else:
                with self._lock:
                    self._proc = proc
                log.info("worker started (pid %d)", proc.pid)
                while proc.poll() is None and not self._stop.wait(0.2):
                    pass
                if proc.poll() is None:  # asked to stop
                    self._terminate(proc)
                    break
                _kill_group(proc.pid)  # pool processes orphaned by the crash
                log.warning("worker (pid %d) exited with code %s", proc.pid, proc.returncode)
                if time.monotonic() - started >= self.healthy_after_s:
                    delay = self.restart_delay_s
            if self._stop.is_set():
                break
            log.warning("restarting the worker in %.0f s", delay)
            if self._stop.wait(delay):
                break
            self.restarts += 1
            delay = min(delay * 2, self.max_restart_delay_s)
        with self._lock:
            self._proc = None

    def _terminate(self, proc: subprocess.Popen[bytes]) -> None:
        log.info("stopping the worker (pid %d)", proc.pid)
        try:
            # SIGTERM to the main process only: Celery's warm shutdown lets the pool finish.
            proc.send_signal(signal.SIGTERM)
        except ProcessLookupError:
            pass
        deadline = time.monotonic() + self.stop_timeout_s
        while proc.poll() is None and time.monotonic() < deadline and not self._force.is_set():
            time.sleep(0.1)
        if proc.poll() is None:
            log.warning("worker did not stop in time: killing it")
        _kill_group(proc.pid)
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            log.error("worker (pid %d) did not die", proc.pid)


def _kill_group(pgid: int) -> None:
    try:
        os.killpg(pgid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def _serve_environment(data_dir: Path) -> dict[str, str]:
    """Return the ``ROADLOAD_*`` variables of the embedded setup on ``data_dir``."""
    return {
        "ROADLOAD_DATA_DIR": str(data_dir),
        "ROADLOAD_DATABASE_URL": f"sqlite:///{data_dir / SERVE_DB_NAME}",
        # A separate file: queue polling never waits for the app database's write lock.
        "ROADLOAD_BROKER_URL": f"sqla+sqlite:///{data_dir / SERVE_BROKER_NAME}",
        # The worker writes its metrics here and the API serves them on its /metrics too.
        "ROADLOAD_METRICS_DIR": str(data_dir / METRICS_DIRNAME),
    }


def _setup_serve_logging() -> None:
    if log.handlers:
        return
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(asctime)s roadload.serve %(levelname)s %(message)s"))
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    log.propagate = False


class _Stop(Exception):
    """SIGTERM arrived: stop like Ctrl-C."""


@_private_files
def _cmd_serve(args: argparse.Namespace) -> int:
    _check_module(API_FACTORY.partition(":")[0], "the API")
    _check_module(WORKER_APP, "the worker")
    _setup_serve_logging()
    data_dir = Path(args.data_dir).expanduser().resolve()
    from roadload_service.filemodes import private_dir, tighten

    try:
        # 0700, and the databases 0600: also what an older version left readable.
        tighten(private_dir(data_dir), (SERVE_DB_NAME, SERVE_BROKER_NAME))
    except OSError as exc:
        raise CliError(f"--data-dir {data_dir}: {exc.strerror}") from None
    from roadload_service.ops import data_dir_lock

    # Held until serve exits: a second server on the same directory (two writers of the same
    # broker and database files) or a restore underneath this one is refused.
    with data_dir_lock(data_dir):
        return _serve_locked(args, data_dir)


def _serve_locked(args: argparse.Namespace, data_dir: Path) -> int:
    embedded = _serve_environment(data_dir)
    for name in ("ROADLOAD_DATABASE_URL", "ROADLOAD_BROKER_URL"):
        if os.environ.get(name) and os.environ[name] != embedded[name]:
            log.warning("serve uses SQLite in %s: ignoring %s", data_dir, name)
    # Exported, so this process's settings and the worker's are the same.
    os.environ.update(embedded)
    settings = _settings()
    try:
        report = migrate_and_seed(settings)
    except _database_errors() as exc:
        raise CliError(f"could not prepare the database: {_one_line(exc)}") from None

    import uvicorn

    from roadload_service.app import create_app

    app = create_app(settings)
    workers = args.workers or default_workers()
    launcher = "import sys; from roadload_cli.service_commands import exec_worker; " + (
        "exec_worker(sys.argv[1:])"
    )
    worker_argv = [
        sys.executable,
        "-c",
        launcher,
        str(_embedded_nice()),
        str(os.getpid()),
        *celery_worker_args(
            workers, args.loglevel, embedded=True, hostname=f"roadload-{os.getpid()}@%h"
        ),
    ]
    worker_env = _worker_environment(dict(os.environ), data_dir)
    # The launcher lowers the priority already; the worker app's own embedded niceness would
    # add to it (celery worker_init), so it is set to 0 in the child.
    worker_env["ROADLOAD_EMBEDDED_NICE"] = "0"
    supervisor = WorkerSupervisor(worker_argv, worker_env)
    server = uvicorn.Server(
        uvicorn.Config(
            app,
            host=args.host,
            port=args.port,
            log_level=args.loglevel,
            **proxy_options(args.forwarded_allow_ips),
        )
    )

    def on_signal(signum: int, frame: FrameType | None) -> None:
        # Outside uvicorn's run (start-up, shutdown): the first signal stops, a second one
        # kills the worker instead of waiting for its warm shutdown.
        if supervisor.stopping:
            supervisor.force()
            return
        raise _Stop

    previous: dict[int, Callable[[int, FrameType | None], Any] | int | None] = {}
    host = f"[{args.host}]" if ":" in args.host else args.host
    try:
        for signum in (signal.SIGTERM, signal.SIGINT):
            previous[signum] = signal.signal(signum, on_signal)
        supervisor.start()
        _print_seed(report)
        print(
            f"roadload serving http://{host}:{args.port} (data in {data_dir}, "
            f"{workers} worker process{'es' if workers != 1 else ''}); Ctrl-C stops",
            flush=True,
        )
        # uvicorn handles SIGINT/SIGTERM itself while it runs (graceful shutdown) and
        # re-raises the signal afterwards, which lands in on_signal above.
        server.run()
        if not server.started:
            raise CliError(f"could not start the API on {host}:{args.port} (see the log above)")
    except (_Stop, KeyboardInterrupt):
        pass
    except SystemExit:
        # uvicorn exits when it cannot bind the port.
        raise CliError(
            f"could not start the API on {host}:{args.port} (see the log above)"
        ) from None
    finally:
        supervisor.stop()
        for number, handler in previous.items():
            signal.signal(number, handler)
    log.info("stopped")
    return 0


# -- parser -----------------------------------------------------------------------------------
def _proxies(text: str) -> list[str]:
    """Parse ``--forwarded-allow-ips``: comma-separated IP addresses or networks; "" is none."""
    import ipaddress

    names = [item.strip() for item in text.split(",") if item.strip()]
    for name in names:
        if name == "*":
            raise argparse.ArgumentTypeError(
                "'*' would trust every client's X-Forwarded-For (any client could choose the "
                "address its sign-in attempts count against): name the proxies' addresses or "
                "networks, e.g. 10.0.0.5 or 172.16.0.0/12"
            )
        try:
            ipaddress.ip_network(name, strict=False)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"not an IP address or network: {name!r} (proxies are named by address, "
                "e.g. 10.0.0.5 or 172.16.0.0/12)"
            ) from None
    return names


_PROXIES_HELP = (
    "reverse proxies (comma-separated IP addresses or networks) whose X-Forwarded-For and "
    "X-Forwarded-Proto are trusted; default none: the client address is the connection's peer"
)


def _port(text: str) -> int:
    value = non_negative_int(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}")
    return value


_LOG_LEVELS = ("critical", "error", "warning", "info", "debug")


def register(sub: argparse._SubParsersAction[Any]) -> None:
    """Add the service commands to the ``roadload`` parser's subcommands ``sub``."""
    db = sub.add_parser("db", help="migrate the service database (ROADLOAD_DATABASE_URL)")
    dsub = db.add_subparsers(dest="action", required=True, parser_class=Parser)
    up = dsub.add_parser("upgrade", help="migrate up (to the latest revision by default)")
    up.add_argument("--revision", default="head", help="target revision [head]")
    up.add_argument(
        "--seed",
        action="store_true",
        help="then create the first-start data (reference regions, default vehicle, admin)",
    )
    up.set_defaults(func=_cmd_db_upgrade)
    down = dsub.add_parser("downgrade", help="migrate down to a revision ('base': empty)")
    down.add_argument("--revision", required=True, help="target revision")
    down.set_defaults(func=_cmd_db_downgrade)
    sd = dsub.add_parser("seed", help="create the first-start data that is missing")
    sd.set_defaults(func=_cmd_db_seed)
    sw = dsub.add_parser(
        "sweep", help="delete files no row names (left by crashes), older than --min-age-s"
    )
    sw.add_argument("--min-age-s", type=float, default=3600.0, help="[3600]")
    sw.set_defaults(func=_cmd_db_sweep)

    admin = sub.add_parser("admin", help="manage users")
    asub = admin.add_subparsers(dest="action", required=True, parser_class=Parser)
    cu = asub.add_parser("create-user", help="create a user (prints a generated password once)")
    cu.add_argument("username")
    cu.add_argument("--role", required=True, choices=("viewer", "engineer", "admin"))
    cu.add_argument(
        "--password-stdin",
        action="store_true",
        help="read the password from standard input instead of generating one",
    )
    cu.set_defaults(func=_cmd_admin_create_user)

    bk = sub.add_parser("backup", help="archive the database and the data directory")
    bk.add_argument("--out", required=True, help="FILE.tar.gz to write")
    bk.set_defaults(func=_cmd_backup)
    rs = sub.add_parser(
        "restore", help="restore a backup archive (stop the server and workers first)"
    )
    rs.add_argument("archive", help="FILE.tar.gz written by `roadload backup`")
    rs.add_argument(
        "--force", action="store_true", help="replace a database or data directory with content"
    )
    rs.set_defaults(func=_cmd_restore)

    api = sub.add_parser("api", help="run the HTTP API (production: no migration at start)")
    api.add_argument("--host", default="127.0.0.1", help="address to listen on [127.0.0.1]")
    api.add_argument("--port", type=_port, default=8000, help="[8000]")
    api.add_argument(
        "--migrate", action="store_true", help="migrate and seed the database before serving"
    )
    api.add_argument(
        "--processes",
        type=positive_int,
        default=1,
        metavar="N",
        help="API processes sharing the port (more use more cores) [1]",
    )
    api.add_argument("--log-level", choices=_LOG_LEVELS, default="info", help="[info]")
    api.add_argument(
        "--forwarded-allow-ips", type=_proxies, default=[], metavar="IPS", help=_PROXIES_HELP
    )
    api.set_defaults(func=_cmd_api)

    wk = sub.add_parser("worker", help="run a Celery worker (prefork pool)")
    wk.add_argument(
        "--concurrency",
        type=positive_int,
        default=default_workers(),
        metavar="N",
        help="pool processes [cores]",
    )
    wk.add_argument("--loglevel", choices=_LOG_LEVELS, default="info", help="[info]")
    wk.add_argument(
        "--nice", type=non_negative_int, default=0, help="lower the CPU priority by this [0]"
    )
    wk.set_defaults(func=_cmd_worker)

    sv = sub.add_parser(
        "serve", help="the embedded server: API + supervised worker on SQLite, one command"
    )
    sv.add_argument("--host", default="127.0.0.1", help="address to listen on [127.0.0.1]")
    sv.add_argument("--port", type=_port, default=8000, help="[8000]")
    sv.add_argument(
        "--workers", type=positive_int, default=None, help="worker pool processes [cores]"
    )
    sv.add_argument(
        "--data-dir", default="./roadload-data", help="databases and files [./roadload-data]"
    )
    sv.add_argument("--loglevel", choices=_LOG_LEVELS, default="info", help="[info]")
    sv.add_argument(
        "--forwarded-allow-ips", type=_proxies, default=[], metavar="IPS", help=_PROXIES_HELP
    )
    sv.set_defaults(func=_cmd_serve)
