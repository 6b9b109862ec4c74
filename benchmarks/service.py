"""Speed of campaigns through the service (Celery workers), each figure beside an in-run peer.

Run: ``python benchmarks/service.py`` (``--skip-production`` leaves out PostgreSQL + Redis).
Prints one table; every row has an absolute figure on this machine and a ratio against a peer
measured in the same run. Rows:

* ``submit_to_succeeded_2w`` (embedded: SQLite + kombu sqla): Region A reference campaign
  (default settings) from `create_campaign` to succeeded with a ``--concurrency 2`` worker;
  peer: ``roadload.run_campaign(..., workers=2)`` in-process. Results are checked identical.
* ``speedup_2w_vs_1w`` (embedded): the same campaign with a ``--concurrency 1`` worker; the
  ratio is its time over the 2-worker time (the speed-up).
* ``queue_overhead_per_chunk`` (embedded, and PostgreSQL + a private redis-server): a campaign of
  many tiny chunks (N=64, L=0.2 km, chunk_size=1) through a ``--concurrency 1`` worker vs
  ``run_campaign(..., workers=1)``: (worker − in-process) / chunks.
* ``submit_to_succeeded_2w`` (production: PostgreSQL + Redis), as the first row.
* ``large_result_*`` (in-process app on SQLite, ``--large-customers`` M, default 10⁶): a
  synthetic result written with `roadload.CampaignResult.save` (per-customer arrays in the
  ``result.json.customers.bin`` sidecar) and four requests through the app: the result page
  (``/results``), the quantile plot, the first customer page and the whole customers CSV,
  each cold (empty caches) and warm; peer: the previous release's path on the same result
  stored inline, ``json.loads`` of the whole result.json and ``CampaignResult.from_dict``
  (what the service did before its first answer), plus the figure or CSV built from it.
  ``--only-large`` runs this section alone.

Worker start-up is not timed (the clock starts once the worker logs "ready"). The production
setup uses a fresh PostgreSQL database created and dropped through the ``test`` database at
127.0.0.1:5432 (``ROADLOAD_TEST_POSTGRES_URL`` overrides) and a private redis-server on a free
port; both are removed in ``finally``. Nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

from sqlalchemy import create_engine, make_url, select, text

import roadload
from roadload_service.auth.models import User
from roadload_service.campaigns import service
from roadload_service.campaigns.models import Campaign
from roadload_service.campaigns.status import campaign_status
from roadload_service.db import create_db_engine, session_factory
from roadload_service.migrations import upgrade
from roadload_service.seed import ADMIN_USERNAME, seed
from roadload_service.settings import Settings

GOALS = {"submit_to_succeeded_2w_s": 15.0, "speedup_2w_vs_1w": 1.7, "large_result_request_s": 1.0}
REPO = Path(__file__).resolve().parent.parent
POSTGRES_URL = os.environ.get(
    "ROADLOAD_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
NUMBA_CACHE_DIR = Path(
    os.environ.get("NUMBA_CACHE_DIR") or Path(tempfile.gettempdir()) / "roadload-test-numba-cache"
)
SEED = 7
REFERENCE: dict[str, Any] = {}  # default settings: N=50, L=20 km, M=region's survey size
TINY: dict[str, Any] = {"simulations_per_situation": 64, "profile_length_km": 0.2}
COMPARED = ("simulations", "customers", "quantiles")
TIMEOUT_S = 900.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Worker:
    """A ``celery worker`` subprocess in its own process group; `stop` ends that group."""

    def __init__(self, settings: Settings, concurrency: int, log: Path) -> None:
        env = dict(os.environ)
        env.update(
            ROADLOAD_DATA_DIR=str(settings.data_dir),
            ROADLOAD_DATABASE_URL=settings.database_url,
            ROADLOAD_BROKER_URL=settings.broker_url,
            ROADLOAD_REAPER_INTERVAL_S="0",
            ROADLOAD_EMBEDDED_NICE="0",
            PYTHONUNBUFFERED="1",
        )
        env.setdefault("NUMBA_CACHE_DIR", str(NUMBA_CACHE_DIR))
        self.log = log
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
                f"bench-{log.stem}@%h",
                "--without-gossip",
                "--without-mingle",
                "--without-heartbeat",
            ],
            env=env,
            stdout=self._fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def wait_ready(self, timeout_s: float = 120.0) -> None:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            if " ready." in self.log.read_text(errors="replace"):
                return
            if self.process.poll() is not None:
                break
            time.sleep(0.05)
        raise RuntimeError(f"worker not ready:\n{self.log.read_text(errors='replace')[-4000:]}")

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=12)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout=10)
        try:
            os.killpg(self.process.pid, signal.SIGKILL)  # stray pool processes, if any
        except (ProcessLookupError, PermissionError):
            pass
        self._fh.close()


class Setup:
    """A migrated, seeded database + broker, and campaigns timed through a worker on it."""

    def __init__(self, name: str, settings: Settings, root: Path) -> None:
        self.name = name
        self.settings = settings
        self.root = root
        upgrade(settings)
        self.engine = create_db_engine(settings)
        self.sessions = session_factory(self.engine)
        with self.sessions() as session:
            seed(session, settings)
            self.owner = session.scalar(select(User.id).where(User.username == ADMIN_USERNAME))

    def worker(self, concurrency: int) -> Worker:
        worker = Worker(self.settings, concurrency, self.root / f"{self.name}-c{concurrency}.log")
        try:
            worker.wait_ready()
        except BaseException:
            worker.stop()
            raise
        return worker

    def run(self, over: dict[str, Any], chunk_size: int | None = None) -> tuple[float, dict, int]:
        """Return (seconds submit → succeeded, result document, chunks) of one campaign."""
        t0 = time.perf_counter()
        with self.sessions() as session:
            c = service.create_campaign(
                session,
                self.settings,
                owner_id=self.owner,  # type: ignore[arg-type]
                region="A",
                seed=SEED,
                settings_overrides=over,
                chunk_size=chunk_size,
            )
            cid, chunks = c.id, c.chunk_count
        while True:
            with self.sessions() as session:
                st = campaign_status(session, cid)
            if st["status"] in ("succeeded", "failed", "cancelled"):
                break
            if time.perf_counter() - t0 > TIMEOUT_S:
                raise RuntimeError(f"campaign {cid} on {self.name}: timeout, {st}")
            time.sleep(0.02)
        elapsed = time.perf_counter() - t0
        if st["status"] != "succeeded":
            raise RuntimeError(f"campaign {cid} on {self.name}: {st}")
        with self.sessions() as session:
            doc = service.load_result(self.settings, session.get(Campaign, cid))  # type: ignore[arg-type]
        return elapsed, doc, chunks

    def close(self) -> None:
        self.engine.dispose()


def in_process(over: dict[str, Any], workers: int) -> tuple[float, dict]:
    t0 = time.perf_counter()
    result = roadload.run_campaign(
        roadload.reference_region("A"),
        roadload.DEFAULT_VEHICLE,
        roadload.CampaignSettings(**over),
        SEED,
        workers=workers,
    )
    return time.perf_counter() - t0, result.to_dict()


def identical(doc: dict, expected: dict) -> bool:
    return all(doc[k] == expected[k] for k in COMPARED)


def best(runs: list[tuple[float, dict, int]]) -> tuple[float, dict, int]:
    return min(runs, key=lambda r: r[0])


class Table:
    def __init__(self) -> None:
        self.rows: list[tuple[str, str, str, str, str, str]] = []

    def add(self, row: str, setup: str, value: str, ratio: str, peer: str, note: str) -> None:
        self.rows.append((row, setup, value, ratio, peer, note))
        print(f"  [{row} / {setup}] {value}  ratio {ratio}  ({peer}) {note}", flush=True)

    def print(self) -> None:
        head = ("row", "setup", "figure", "ratio", "peer", "check / goal")
        widths = [max(len(r[i]) for r in [head, *self.rows]) for i in range(len(head))]
        line = "  ".join("-" * w for w in widths)
        print()
        print("  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)))
        print(line)
        for r in self.rows:
            print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))


def overhead_row(table: Table, setup: Setup, tiny_ref: tuple[float, dict], repeats: int) -> None:
    """Tiny-chunk campaign through a concurrency-1 worker (best of ``repeats``)."""
    worker = setup.worker(1)
    try:
        t, doc, chunks = best([setup.run(TINY, chunk_size=1) for _ in range(repeats)])
    finally:
        worker.stop()
    t_ref, expected = tiny_ref
    per_chunk_ms = (t - t_ref) / chunks * 1e3
    table.add(
        "queue_overhead_per_chunk",
        setup.name,
        f"{per_chunk_ms:.1f} ms/chunk",
        f"{t / t_ref:.2f}x",
        f"worker c=1 {t:.2f} s vs in-process w=1 {t_ref:.2f} s, {chunks} chunks",
        f"identical: {identical(doc, expected)}",
    )


def reference_2w_row(table: Table, setup: Setup, ref2: tuple[float, dict]) -> float:
    worker = setup.worker(2)
    try:
        t, doc, chunks = setup.run(REFERENCE)
    finally:
        worker.stop()
    t_ref, expected = ref2
    table.add(
        "submit_to_succeeded_2w",
        setup.name,
        f"{t:.2f} s",
        f"{t / t_ref:.2f}x",
        f"in-process run_campaign w=2 {t_ref:.2f} s, {chunks} chunks",
        f"identical: {identical(doc, expected)}; goal <= {GOALS['submit_to_succeeded_2w_s']} s",
    )
    return t


def fresh_postgres_database() -> tuple[str, str]:
    """Create an empty database through the admin URL's database; return (name, its URL)."""
    name = f"rl_bench_{uuid.uuid4().hex[:12]}"
    admin = create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
    finally:
        admin.dispose()
    return name, make_url(POSTGRES_URL).set(database=name).render_as_string(hide_password=False)


def drop_postgres_database(name: str) -> None:
    admin = create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    finally:
        admin.dispose()


def start_redis(port: int) -> subprocess.Popen[bytes]:
    import redis

    exe = shutil.which("redis-server")
    if exe is None:
        raise RuntimeError("redis-server not installed")
    proc = subprocess.Popen(
        [exe, "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 10
    while True:
        try:
            if redis.Redis(port=port, socket_timeout=1).ping():
                return proc
        except redis.RedisError:
            pass
        if time.monotonic() > deadline or proc.poll() is not None:
            stop_process(proc)
            raise RuntimeError(f"redis-server on port {port} did not start")
        time.sleep(0.05)


def stop_process(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def _store_large(settings: Settings, m: int) -> tuple[int, int, dict[str, str], Path]:
    """Store a synthetic M-customer result as two succeeded campaigns, sidecar and inline.

    Returns the sidecar campaign's id, the inline one's, the owner's headers and the inline
    result.json: every array in it, as the previous release stored any M (the peer's input).
    """
    sys.path.insert(0, str(REPO))  # the tests' synthetic result and row factories
    from tests.service.campaigns.synthetic import synthetic_result
    from tests.service.factories import make_campaign

    from roadload_service.auth.tokens import create_token
    from roadload_service.campaigns.storage import result_relpath
    from roadload_service.jobs import service as jobs
    from roadload_service.jobs.models import Job, JobKind, JobStatus

    result = synthetic_result(m, seed=SEED)
    ids: list[int] = []
    with session_factory(create_db_engine(settings))() as session:
        owner_id = 0
        for inline_max in (None, m):
            campaign = make_campaign(session, settings.data_dir)
            campaign.settings = result.settings.to_dict()
            if owner_id:
                campaign.owner_id = owner_id
            owner_id = campaign.owner_id
            job = Job(kind=JobKind.CAMPAIGN.value, status=JobStatus.RUNNING.value)
            job.owner_id = owner_id
            session.add(job)
            session.flush()
            campaign.job_id = job.id
            relpath = result_relpath(campaign.id)
            (settings.data_dir / relpath).parent.mkdir(parents=True, exist_ok=True)
            result.save(settings.data_dir / relpath, inline_max=inline_max)
            jobs.mark_succeeded(session, job.id)
            campaign.result_path = relpath
            ids.append(campaign.id)
        session.commit()
    token = create_token(settings, owner_id)
    inline = settings.data_dir / result_relpath(ids[1])
    return ids[0], ids[1], {"Authorization": f"Bearer {token}"}, inline


def large_result_rows(table: Table, root: Path, m: int, repeats: int) -> None:
    """Time the result page, quantile plot, first customer page and CSV of an M-customer result."""
    import json

    from fastapi.testclient import TestClient

    from roadload_service.app import create_app
    from roadload_service.campaigns import customers, plots, result_files

    settings = Settings(data_dir=root / "large")
    upgrade(settings)
    campaign_id, inline_id, headers, inline = _store_large(settings, m)
    base = f"/api/v1/campaigns/{campaign_id}"
    criterion = roadload.CampaignSettings().criteria[0]
    requests = {
        "result_page": f"{base}/results",
        "quantile_plot": f"{base}/plots/quantile?criterion={criterion}",
        "first_customer_page": f"{base}/customers",
        "customers_csv": f"{base}/results.csv",
    }
    timings: dict[str, tuple[float, float, int]] = {}
    result_files.clear_caches()
    with TestClient(create_app(settings)) as client:
        # The app's own first-request costs (connections, token checks) are not the result's.
        client.get(base, headers=headers).raise_for_status()
        t0 = time.perf_counter()
        old_page = client.get(f"/api/v1/campaigns/{inline_id}/results", headers=headers)
        old_page_s = time.perf_counter() - t0
        old_page.raise_for_status()
        del old_page
        for name, url in requests.items():
            runs = []
            for _ in range(1 + repeats):
                t0 = time.perf_counter()
                response = client.get(url, headers=headers)
                runs.append(time.perf_counter() - t0)
                if response.status_code != 200:
                    raise RuntimeError(f"{url}: {response.status_code} {response.text[:200]}")
            timings[name] = (runs[0], min(runs[1:]), len(response.content))
    sidecar = settings.data_dir / f"campaigns/{campaign_id}/result.json.customers.bin"
    stored_mb = (settings.data_dir / f"campaigns/{campaign_id}/result.json").stat().st_size / 1e6

    # The previous release's path, on the same result stored inline.
    text = inline.read_bytes()
    t0 = time.perf_counter()
    doc = json.loads(text)
    roadload.CampaignResult.from_dict(doc)
    parse_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    plots.quantile_figure([("peer", doc)], criterion)
    plot_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    csv_mb = len(customers.customers_csv(doc)) / 1e6
    csv_s = time.perf_counter() - t0
    peers = {
        "result_page": (old_page_s, "GET /results of the inline copy: all of it sent"),
        "quantile_plot": (parse_s + plot_s, "json.loads + from_dict + figure"),
        "first_customer_page": (parse_s, "json.loads + from_dict (no page route before)"),
        "customers_csv": (parse_s + csv_s, f"json.loads + from_dict + whole CSV {csv_mb:.0f} MB"),
    }
    setup = f"app, M={m:,}"
    for name, (cold, warm, size) in timings.items():
        peer, how = peers[name]
        table.add(
            f"large_result_{name}",
            setup,
            f"{cold:.3f} s cold, {warm:.3f} s warm",
            f"{peer / cold:.1f}x faster",
            f"previous path {peer:.2f} s ({how}; inline result.json {len(text) / 1e6:.0f} MB)",
            f"{size / 1e6:.2f} MB sent; result.json {stored_mb:.2f} MB + sidecar "
            f"{sidecar.stat().st_size / 1e6:.0f} MB; "
            + (
                "streamed, no goal"
                if name == "customers_csv"
                else f"goal <= {GOALS['large_result_request_s']:g} s"
            ),
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--skip-production", action="store_true")
    parser.add_argument("--repeats", type=int, default=2, help="repeats of the tiny campaigns")
    parser.add_argument(
        "--large-customers", type=int, default=1_000_000, help="M of the large-result rows"
    )
    parser.add_argument("--only-large", action="store_true", help="the large-result rows only")
    args = parser.parse_args()
    table = Table()
    print(f"cpus: {os.cpu_count()}, load average: {os.getloadavg()}", flush=True)
    if args.only_large:
        root = Path(tempfile.mkdtemp(prefix="rl-bench-large-"))
        try:
            large_result_rows(table, root, args.large_customers, args.repeats)
        finally:
            shutil.rmtree(root, ignore_errors=True)
        table.print()
        return

    # In-process peers. One small warm-up so numba's cache is loaded before timing.
    in_process({"simulations_per_situation": 2, "profile_length_km": 0.2}, 1)
    ref2 = in_process(REFERENCE, 2)
    tiny_ref = min((in_process(TINY, 1) for _ in range(args.repeats)), key=lambda r: r[0])
    print(f"  in-process: reference w=2 {ref2[0]:.2f} s, tiny w=1 {tiny_ref[0]:.2f} s", flush=True)

    root = Path(tempfile.mkdtemp(prefix="rl-bench-service-"))
    try:
        emb = Setup("embedded", Settings(data_dir=root / "emb"), root)
        try:
            t2 = reference_2w_row(table, emb, ref2)
            worker = emb.worker(1)
            try:
                t1, doc, _ = emb.run(REFERENCE)
            finally:
                worker.stop()
            table.add(
                "speedup_2w_vs_1w",
                "embedded",
                f"{t1:.2f} s (c=1)",
                f"{t1 / t2:.2f}x",
                f"worker c=1 {t1:.2f} s vs c=2 {t2:.2f} s",
                f"identical: {identical(doc, ref2[1])}; goal >= {GOALS['speedup_2w_vs_1w']}x",
            )
            overhead_row(table, emb, tiny_ref, args.repeats)
        finally:
            emb.close()

        if not args.skip_production:
            db_name: str | None = None
            redis_proc: subprocess.Popen[bytes] | None = None
            prod: Setup | None = None
            try:
                db_name, db_url = fresh_postgres_database()
                port = free_port()
                redis_proc = start_redis(port)
                settings = Settings(
                    data_dir=root / "prod",
                    database_url=db_url,
                    broker_url=f"redis://127.0.0.1:{port}/0",
                )
                prod = Setup("postgres+redis", settings, root)
                overhead_row(table, prod, tiny_ref, args.repeats)
                reference_2w_row(table, prod, ref2)
            except Exception as exc:  # report what could be measured
                print(f"  production setup: {type(exc).__name__}: {exc}", flush=True)
            finally:
                if prod is not None:
                    prod.close()
                if redis_proc is not None:
                    stop_process(redis_proc)
                if db_name is not None:
                    drop_postgres_database(db_name)
        large_result_rows(table, root, args.large_customers, args.repeats)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    table.print()


if __name__ == "__main__":
    main()
