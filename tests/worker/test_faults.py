"""Faults under real workers: killed pool processes, a killed worker, Redis restarted empty, cancel.

Every test runs a campaign long enough that its chunks take about a second each, injects the
fault while a chunk is running, and checks that the campaign still completes once with the
numbers of an uninterrupted in-process `roadload.run_campaign` (same seed and settings), or,
for cancel, that it stops within one chunk's time.

Processes are killed by the pids read from ``/proc`` as children of *this test's* worker
subprocess, never by name; every wait is bounded; every subprocess started here is stopped by
a finalizer (the conftest's ``start_worker`` for workers, ``restartable_redis`` for Redis).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from functools import cache
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select

import roadload
from roadload_service.campaigns import service
from roadload_service.campaigns.models import Campaign, CampaignChunk, CampaignTask
from roadload_service.campaigns.status import campaign_status
from roadload_service.jobs.models import Job
from roadload_service.settings import Settings
from tests.hardening.figures import record
from tests.worker.conftest import Setup, Worker, _free_port

SEED = 20261213
# Four chunks of one customer, each 0.6-1 s of simulation (15 profiles of 45 km).
LONG: dict[str, Any] = {
    "simulations_per_situation": 4,
    "profile_length_km": 45.0,
    "virtual_customers": 200,
    "bootstrap_replicates": 50,
}
TERMINAL = ("succeeded", "failed", "cancelled")
# A short reaper, so a chunk whose attempt died is sent again within the tests' bounds. The
# staleness must exceed a chunk's queueing time, or the reaper re-sends queued chunks too.
FAST_REAPER = {"ROADLOAD_REAPER_INTERVAL_S": "0.5", "ROADLOAD_REAPER_STALE_S": "3"}
RECOVERY_TIMEOUT_S = 60.0


@cache
def reference() -> dict[str, Any]:
    """The in-process result (what ``roadload campaign run`` gives) for LONG and SEED."""
    doc: dict[str, Any] = roadload.run_campaign(
        roadload.reference_region("A"),
        roadload.DEFAULT_VEHICLE,
        roadload.CampaignSettings(**LONG),
        SEED,
    ).to_dict()
    return doc


# -- helpers ------------------------------------------------------------------------------------
def create(setup: Setup, settings: Settings, **kw: Any) -> Campaign:
    kw.setdefault("settings_overrides", LONG)
    with setup.sessions() as session:
        return service.create_campaign(
            session, settings, owner_id=setup.owner_id, region="A", seed=SEED, chunk_size=1, **kw
        )


def status(setup: Setup, campaign_id: int) -> dict[str, Any]:
    with setup.sessions() as session:
        st: dict[str, Any] = campaign_status(session, campaign_id)
        return st


def wait_for(
    setup: Setup,
    campaign_id: int,
    done: Callable[[dict[str, Any]], bool] = lambda s: s["status"] in TERMINAL,
    timeout_s: float = RECOVERY_TIMEOUT_S,
    workers: tuple[Worker, ...] = (),
) -> dict[str, Any]:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        st = status(setup, campaign_id)
        if done(st):
            return st
        time.sleep(0.05)
    logs = "\n".join(w.text()[-3000:] for w in workers)
    raise AssertionError(f"campaign {campaign_id} stuck at {status(setup, campaign_id)}\n{logs}")


def tasks(setup: Setup, campaign_id: int) -> list[CampaignTask]:
    with setup.sessions() as session:
        rows = session.scalars(
            select(CampaignTask).where(CampaignTask.campaign_id == campaign_id)
        ).all()
        session.expunge_all()
        return list(rows)


def chunk_indices(setup: Setup, campaign_id: int) -> list[int]:
    with setup.sessions() as session:
        return list(
            session.scalars(
                select(CampaignChunk.chunk_index).where(CampaignChunk.campaign_id == campaign_id)
            )
        )


def running_chunks(setup: Setup, campaign_id: int) -> set[int]:
    """Chunks with an attempt started and no stored row."""
    done = set(chunk_indices(setup, campaign_id))
    return {
        t.chunk_index
        for t in tasks(setup, campaign_id)
        if t.kind == "chunk" and t.started_at is not None and t.chunk_index not in done
    }


def wait_chunk_running(setup: Setup, campaign_id: int, worker: Worker) -> set[int]:
    """Wait until a chunk runs (attempt counted, not stored) while the campaign is < 1 done."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < 30:
        running = running_chunks(setup, campaign_id)
        st = status(setup, campaign_id)
        if running and st["status"] == "running" and st["progress"] < 1.0:
            time.sleep(0.3)  # well inside the chunk (about a second), past its first beat
            return running
        time.sleep(0.02)
    raise AssertionError(f"no chunk started: {status(setup, campaign_id)}\n{worker.text()[-3000:]}")


def children(pid: int) -> list[int]:
    """Direct children of ``pid``, from ``/proc/<pid>/task/*/children``."""
    found: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            found += [int(p) for p in (task / "children").read_text().split()]
        except (FileNotFoundError, ProcessLookupError):
            pass
    return sorted(set(found))


def pool_children(worker: Worker) -> list[int]:
    """The pool processes of our worker subprocess (its children that are Python processes)."""
    pids = []
    for pid in children(worker.process.pid):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
        except FileNotFoundError:
            continue
        if b"celery" in cmd or b"python" in cmd:
            pids.append(pid)
    return pids


def cpu_ticks(pid: int) -> int:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except FileNotFoundError:
        return -1
    return int(fields[11]) + int(fields[12])  # utime + stime


def busy_pool_child(worker: Worker) -> int:
    """The pool process using CPU (the one running a chunk), by its CPU time over 0.2 s."""
    pids = pool_children(worker)
    assert pids, f"worker {worker.process.pid} has no pool processes"
    before = {p: cpu_ticks(p) for p in pids}
    time.sleep(0.2)
    delta = {p: cpu_ticks(p) - before[p] for p in pids}
    pid = max(delta, key=lambda p: delta[p])
    assert delta[pid] > 0, f"no busy pool process among {delta}"
    return pid


def wait_gone(pid: int, timeout_s: float = 5.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except FileNotFoundError:
            return
        if state in ("Z", "X"):
            return
        time.sleep(0.02)
    raise AssertionError(f"process {pid} still alive {timeout_s} s after SIGKILL")


def assert_completed_once(setup: Setup, settings: Settings, campaign_id: int) -> None:
    """Succeeded, one row per planned chunk, and the numbers of the in-process run."""
    st = status(setup, campaign_id)
    assert st["status"] == "succeeded", st
    rows = chunk_indices(setup, campaign_id)
    assert sorted(rows) == list(range(st["chunks_total"])), rows  # each chunk stored once
    assert st["chunks_done"] == st["chunks_total"] == LONG["simulations_per_situation"]
    with setup.sessions() as session:
        campaign = session.get(Campaign, campaign_id)
        assert campaign is not None
        job = session.get(Job, campaign.job_id)
        assert job is not None and job.finished_at is not None and job.error is None
        doc = service.load_result(settings, campaign)
    ref = reference()
    for key in ("simulations", "customers", "quantiles", "draws", "design_quantile_interval"):
        assert doc[key] == ref[key], key
    assert doc["seed"] == SEED and doc["settings"] == ref["settings"]
    time.sleep(0.3)  # a late redelivery must change nothing
    assert status(setup, campaign_id)["status"] == "succeeded"
    assert sorted(chunk_indices(setup, campaign_id)) == sorted(rows)


def cancel(setup: Setup, settings: Settings, campaign_id: int) -> None:
    """Cancel once, as the API does; no retry (a busy-database refusal is a service bug)."""
    with setup.sessions() as session:
        service.cancel_campaign(session, settings, campaign_id)


@pytest.fixture
def cleanup_campaigns(setup: Setup) -> Iterator[list[int]]:
    """Campaign ids to cancel after the test if still active (so no other reaper sees them)."""
    ids: list[int] = []
    yield ids
    for cid in ids:
        try:
            cancel(setup, setup.settings, cid)
        except service.CampaignStateError:
            pass  # finished, as it should be


@pytest.fixture
def worker_factory(start_worker: Callable[..., Worker]) -> Iterator[Callable[..., Worker]]:
    """`start_worker`, whose workers are killed at the end of the test instead of stopped.

    A warm shutdown costs seconds per worker (on the SQL transport up to the conftest's 12 s
    wait); the test is over, so each worker's main process and then its pool processes (read
    from /proc as its children just before) are sent SIGKILL by pid. The conftest's finalizer
    then finds the worker gone and only sweeps its process group.
    """
    started: list[Worker] = []

    def start(settings: Settings, **kw: Any) -> Worker:
        worker = start_worker(settings, **kw)
        started.append(worker)
        return worker

    yield start
    for worker in started:
        if worker.process.poll() is None:
            pool = children(worker.process.pid)
            worker.process.kill()  # first, so it forks no replacement
            worker.process.wait(timeout=10)
            for pid in pool:
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass


@pytest.fixture(scope="module", autouse=True)
def _reference_first() -> None:
    reference()  # computed before any worker competes for the CPU


# -- 1. kill -9 of the pool process running a chunk ---------------------------------------------
def test_kill_of_the_pool_process_running_a_chunk(
    setup: Setup, worker_factory: Callable[..., Worker], cleanup_campaigns: list[int]
) -> None:
    settings = setup.with_broker("fault-pool")
    worker = worker_factory(settings, concurrency=1, **FAST_REAPER)
    t0 = time.monotonic()
    campaign = create(setup, settings)
    cleanup_campaigns.append(campaign.id)
    wait_chunk_running(setup, campaign.id, worker)
    victim = busy_pool_child(worker)
    assert victim in children(worker.process.pid)
    # Measuring which process is busy takes a while, during which the chunk may have ended:
    # kill only while one runs (one pool process: it is the victim's), so the kill is mid-chunk.
    wait_chunk_running(setup, campaign.id, worker)
    os.kill(victim, signal.SIGKILL)
    wait_gone(victim)
    killed_at = time.monotonic()
    running = running_chunks(setup, campaign.id)  # the chunk the victim was running
    assert running, "the killed process had no chunk running"
    st = wait_for(setup, campaign.id, workers=(worker,))
    assert_completed_once(setup, settings, campaign.id)
    assert worker.process.poll() is None  # the main process survived and replaced the child
    attempts = {t.chunk_index: t.attempts for t in tasks(setup, campaign.id) if t.kind == "chunk"}
    assert all(attempts[i] >= 2 for i in running), attempts  # the killed chunk ran again
    record("faults injected", 1, context=f"{setup.name}: pool kill mid-chunk")
    record("faults survived", 1, context=f"{setup.name}: pool kill mid-chunk")
    print(
        f"\n[{setup.name}] pool process {victim} killed during chunk(s) {sorted(running)}; "
        f"{st['status']} {time.monotonic() - killed_at:.2f} s later "
        f"({time.monotonic() - t0:.2f} s in all); attempts {attempts}"
    )


# -- 2. kill -9 of the worker's main process, then a new worker --------------------------------
def test_kill_of_the_worker_main_process_then_a_new_worker(
    setup: Setup, worker_factory: Callable[..., Worker], cleanup_campaigns: list[int]
) -> None:
    settings = setup.with_broker("fault-main")
    first = worker_factory(settings, concurrency=2, **FAST_REAPER)
    t0 = time.monotonic()
    campaign = create(setup, settings)
    cleanup_campaigns.append(campaign.id)
    running = wait_chunk_running(setup, campaign.id, first)
    pool = pool_children(first)
    assert pool, "the worker has no pool processes"
    os.kill(first.process.pid, signal.SIGKILL)
    first.process.wait(timeout=5)
    killed_at = time.monotonic()
    # What `roadload serve`'s supervisor does: start a new worker on the same broker. Two pool
    # processes: copies of a chunk the reaper re-sent meanwhile are dropped while its attempt
    # beats, so they count no attempt: each chunk ran at most twice (the killed attempt and one).
    second = worker_factory(settings, concurrency=2, **FAST_REAPER)
    st = wait_for(setup, campaign.id, workers=(first, second))
    assert_completed_once(setup, settings, campaign.id)
    orphans = [p for p in pool if Path(f"/proc/{p}").exists() and cpu_ticks(p) >= 0]
    attempts = {t.chunk_index: t.attempts for t in tasks(setup, campaign.id) if t.kind == "chunk"}
    assert max(attempts.values()) <= 2, attempts
    record("faults injected", 1, context=f"{setup.name}: worker main process kill")
    record("faults survived", 1, context=f"{setup.name}: worker main process kill")
    print(
        f"\n[{setup.name}] main process killed during chunk(s) {sorted(running)}; "
        f"{st['status']} {time.monotonic() - killed_at:.2f} s later "
        f"({time.monotonic() - t0:.2f} s in all); attempts {attempts}; "
        f"pool processes still present afterwards: {orphans}"
    )


# -- 3. Redis restarted empty mid-run ------------------------------------------------------------
class RestartableRedis:
    """A redis-server of this test on a fixed free port, without persistence."""

    def __init__(self) -> None:
        exe = shutil.which("redis-server")
        if exe is None:
            if os.environ.get("ROADLOAD_REQUIRE_SERVICES") == "1":
                pytest.fail("redis-server not installed (ROADLOAD_REQUIRE_SERVICES=1)")
            pytest.skip("redis-server not installed")
        self.exe = exe
        self.port = _free_port()
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> None:
        import redis

        self.process = subprocess.Popen(
            [
                self.exe,
                "--port",
                str(self.port),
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
        t0 = time.monotonic()
        while time.monotonic() - t0 < 10:
            try:
                if redis.Redis(port=self.port, socket_timeout=1).ping():
                    return
            except redis.RedisError:
                pass
            if self.process.poll() is not None:
                break
            time.sleep(0.05)
        self.stop()
        raise AssertionError(f"redis-server on port {self.port} did not start")

    def stop(self) -> None:
        proc = self.process
        if proc is not None and proc.poll() is None:
            proc.kill()  # as a crash: nothing saved (and nothing to save)
            proc.wait(timeout=10)

    def keys(self) -> int:
        import redis

        return int(redis.Redis(port=self.port, socket_timeout=1).dbsize())


@pytest.fixture
def restartable_redis() -> Iterator[RestartableRedis]:
    server = RestartableRedis()
    server.start()
    try:
        yield server
    finally:
        server.stop()


# Redis is the broker of the production setup only: run this test there alone.
@pytest.mark.parametrize("setup", ["production"], indirect=True)
def test_redis_restarted_empty_mid_run(
    setup: Setup,
    worker_factory: Callable[..., Worker],
    restartable_redis: RestartableRedis,
    cleanup_campaigns: list[int],
) -> None:
    from fastapi.testclient import TestClient

    from roadload_service.app import create_app

    settings = setup.settings.model_copy(update={"broker_url": restartable_redis.url})
    worker = worker_factory(settings, concurrency=1, **FAST_REAPER)
    campaign = create(setup, settings)
    cleanup_campaigns.append(campaign.id)
    wait_chunk_running(setup, campaign.id, worker)
    assert restartable_redis.keys() > 0  # the queued chunks are in Redis
    with TestClient(create_app(settings)) as client:
        assert client.get("/readyz").status_code == 200
        restartable_redis.stop()
        stopped_at = time.monotonic()
        down = client.get("/readyz")
        assert down.status_code == 503, down.text
        assert down.json()["checks"]["broker"].startswith("broker unreachable"), down.json()
        assert down.json()["checks"]["database"] == "ok"
        time.sleep(max(0.0, 1.0 - (time.monotonic() - stopped_at)))  # down about a second
        restartable_redis.start()
        assert client.get("/readyz").status_code == 200
    restarted_at = time.monotonic()
    st = wait_for(setup, campaign.id, workers=(worker,))
    assert_completed_once(setup, settings, campaign.id)
    assert worker.process.poll() is None
    attempts = {t.chunk_index: t.attempts for t in tasks(setup, campaign.id) if t.kind == "chunk"}
    record("faults injected", 1, context=f"{setup.name}: Redis restarted empty")
    record("faults survived", 1, context=f"{setup.name}: Redis restarted empty")
    print(
        f"\n[{setup.name}] Redis restarted empty; {st['status']} "
        f"{time.monotonic() - restarted_at:.2f} s after the restart; attempts {attempts}"
    )


# -- 4. cancel within one chunk's time ---------------------------------------------------------
def test_cancel_mid_run_stops_within_one_chunk(
    setup: Setup, worker_factory: Callable[..., Worker], cleanup_campaigns: list[int]
) -> None:
    settings = setup.with_broker("fault-cancel")
    worker = worker_factory(settings, concurrency=2, **FAST_REAPER)
    big = {**LONG, "simulations_per_situation": 12}
    campaign = create(setup, settings, settings_overrides=big)
    cleanup_campaigns.append(campaign.id)
    wait_for(setup, campaign.id, lambda s: s["chunks_done"] >= 2, timeout_s=30, workers=(worker,))
    wait_chunk_running(setup, campaign.id, worker)
    # One chunk's time, measured on the chunks already stored (attempt start → stored).
    with setup.sessions() as session:
        stored = {
            c.chunk_index: c.created_at
            for c in session.scalars(
                select(CampaignChunk).where(CampaignChunk.campaign_id == campaign.id)
            )
        }
    chunk_s = max(
        (stored[t.chunk_index] - t.started_at).total_seconds()
        for t in tasks(setup, campaign.id)
        if t.kind == "chunk" and t.chunk_index in stored and t.started_at is not None
    )
    before = set(chunk_indices(setup, campaign.id))
    running = running_chunks(setup, campaign.id)
    cancel(setup, settings, campaign.id)
    t0 = time.monotonic()
    st = wait_for(setup, campaign.id, timeout_s=10, workers=(worker,))
    stopped_in = time.monotonic() - t0
    assert st["status"] == "cancelled", st
    time.sleep(1.0)  # queued chunks are delivered meanwhile, and must not run
    after = set(chunk_indices(setup, campaign.id))
    new = after - before
    assert new <= running, (sorted(before), sorted(running), sorted(after))
    assert len(after) < big["simulations_per_situation"]
    assert status(setup, campaign.id)["status"] == "cancelled"
    assert stopped_in <= chunk_s + 0.5, (stopped_in, chunk_s)
    print(
        f"\n[{setup.name}] cancelled {stopped_in:.2f} s after the request (one chunk: "
        f"{chunk_s:.2f} s); rows {len(before)} before, {len(after)} after, "
        f"running at the cancel {sorted(running)}, stored after it {sorted(new)}"
    )
