"""Campaigns through real Celery workers, on the embedded and the production setup.

Every test uses the real database and broker of its setup; the worker is a ``celery worker``
subprocess (prefork pool). The in-process reference is `roadload.run_campaign`, i.e. what
``roadload campaign run`` computes for the same seed and settings.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime, timedelta
from functools import cache
from typing import Any

import pytest
from sqlalchemy import func, select, update

import roadload
from roadload_service.campaigns import flows, scheduled, service
from roadload_service.campaigns.models import Campaign, CampaignChunk, CampaignTask
from roadload_service.campaigns.status import campaign_status
from roadload_service.jobs.models import Job
from tests.worker.brokers import delete_messages
from tests.worker.conftest import Setup, Worker, _free_port

SEED = 20261212
SMALL = {
    "simulations_per_situation": 4,
    "profile_length_km": 0.4,
    "virtual_customers": 100,
    "bootstrap_replicates": 50,
}
TERMINAL = ("succeeded", "failed", "cancelled")


@cache
def reference() -> dict[str, Any]:
    """The CLI's result for region A, the default vehicle, SMALL and SEED."""
    result = roadload.run_campaign(
        roadload.reference_region("A"),
        roadload.DEFAULT_VEHICLE,
        roadload.CampaignSettings(**SMALL),  # type: ignore[arg-type]
        SEED,
    )
    return result.to_dict()


def create(setup: Setup, settings: Any = None, **kw: Any) -> Campaign:
    kw.setdefault("settings_overrides", SMALL)
    kw.setdefault("seed", SEED)
    kw.setdefault("chunk_size", 1)
    with setup.sessions() as session:
        return service.create_campaign(
            session, settings or setup.settings, owner_id=setup.owner_id, region="A", **kw
        )


def status(setup: Setup, campaign_id: int) -> dict[str, Any]:
    with setup.sessions() as session:
        return campaign_status(session, campaign_id)


def wait_for(
    setup: Setup,
    campaign_id: int,
    done: Callable[[dict[str, Any]], bool] = lambda s: s["status"] in TERMINAL,
    timeout_s: float = 60.0,
    worker: Worker | None = None,
) -> dict[str, Any]:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        st = status(setup, campaign_id)
        if done(st):
            return st
        time.sleep(0.05)
    log = worker.text()[-3000:] if worker else ""
    raise AssertionError(f"campaign {campaign_id} stuck at {status(setup, campaign_id)}\n{log}")


def chunk_rows(setup: Setup, campaign_id: int) -> int:
    with setup.sessions() as session:
        return int(
            session.scalar(
                select(func.count())
                .select_from(CampaignChunk)
                .where(CampaignChunk.campaign_id == campaign_id)
            )
            or 0
        )


def assert_matches_reference(setup: Setup, campaign_id: int) -> dict[str, Any]:
    with setup.sessions() as session:
        campaign = session.get(Campaign, campaign_id)
        assert campaign is not None
        doc = service.load_result(setup.settings, campaign)
    ref = reference()
    for key in ("simulations", "draws", "customers", "quantiles", "design_quantile_interval"):
        assert doc[key] == ref[key], key
    assert doc["seed"] == SEED
    assert doc["settings"] == ref["settings"]
    return doc


@pytest.fixture(scope="module")
def main_worker(setup: Setup, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Worker]:
    """A concurrency-2 worker on the setup's main broker, for the whole module."""
    worker = Worker(setup.settings, 2, tmp_path_factory.mktemp("w") / "main.log", {})
    try:
        worker.wait_ready()
        yield worker
    finally:
        worker.stop()


# -- the result through the workers equals the CLI's ------------------------------------------
def test_campaign_through_the_worker_equals_the_in_process_run(
    setup: Setup, main_worker: Worker
) -> None:
    t0 = time.monotonic()
    campaign = create(setup)
    st = wait_for(setup, campaign.id, worker=main_worker)
    elapsed = time.monotonic() - t0
    assert st["status"] == "succeeded", st
    assert st["progress"] == 1.0 and st["chunks_done"] == st["chunks_total"] == 4
    assert_matches_reference(setup, campaign.id)
    print(f"\n[{setup.name}] 4 chunks, concurrency 2: {elapsed:.2f} s create→succeeded")


def test_concurrency_one_and_other_chunking_give_the_same_result(
    setup: Setup, start_worker: Callable[..., Worker]
) -> None:
    solo = setup.with_broker("solo")
    worker = start_worker(solo, concurrency=1)
    t0 = time.monotonic()
    a = create(setup, solo, chunk_size=1)
    b = create(setup, solo, chunk_size=3)  # chunks of 3 and 1 customers
    for c in (a, b):
        assert wait_for(setup, c.id, worker=worker)["status"] == "succeeded"
        assert_matches_reference(setup, c.id)
    print(f"\n[{setup.name}] 2 campaigns, concurrency 1: {time.monotonic() - t0:.2f} s")


def test_random_seed_is_recorded_and_variant_reuses_it(setup: Setup, main_worker: Worker) -> None:
    parent = create(setup, seed=None)
    assert isinstance(parent.seed, int) and parent.seed >= 0
    with setup.sessions() as session:
        variant = service.create_variant(
            session,
            setup.settings,
            parent.id,
            owner_id=setup.owner_id,
            vehicle_overrides={"tyre_stiffness_factor": 1.25},
        )
    assert variant.seed == parent.seed and variant.parent_id == parent.id
    assert variant.settings == parent.settings
    assert variant.dataset_version_id == parent.dataset_version_id
    for c in (parent, variant):
        assert wait_for(setup, c.id, worker=main_worker)["status"] == "succeeded"
    with setup.sessions() as session:
        docs = [
            service.load_result(setup.settings, session.get(Campaign, c.id))  # type: ignore[arg-type]
            for c in (parent, variant)
        ]
    # Common random numbers: same roads and speeds, different damage.
    assert docs[0]["draws"] == docs[1]["draws"]
    assert docs[0]["simulations"] != docs[1]["simulations"]
    kt = docs[0]["vehicle"]["tyre_stiffness_n_per_m"]
    assert docs[1]["vehicle"]["tyre_stiffness_n_per_m"] == pytest.approx(1.25 * kt)


def test_invalid_settings_are_refused_with_a_readable_message(setup: Setup) -> None:
    with pytest.raises(service.CampaignInputError, match="profile_length_km"):
        create(setup, settings_overrides={"profile_length_km": -1.0})
    with pytest.raises(service.CampaignInputError, match="unknown setting"):
        create(setup, settings_overrides={"no_such_setting": 1})
    with pytest.raises(service.CampaignInputError, match="vehicle overrides"):
        create(setup, vehicle_overrides={"wings": 2})
    with pytest.raises(service.CampaignInputError, match="at most"):
        create(setup, settings_overrides={"simulations_per_situation": 10**6})


# -- cancellation ---------------------------------------------------------------------------
def test_cancel_stops_the_campaign_within_one_chunk(setup: Setup, main_worker: Worker) -> None:
    # Long enough to cancel mid-way: 60 chunks of one customer, 15 profiles of 20 km each.
    big = {**SMALL, "simulations_per_situation": 60, "profile_length_km": 20.0}
    campaign = create(setup, settings_overrides=big)
    wait_for(setup, campaign.id, lambda s: s["chunks_done"] >= 2, worker=main_worker)
    with setup.sessions() as session:
        service.cancel_campaign(session, setup.settings, campaign.id)
    t0 = time.monotonic()
    st = wait_for(setup, campaign.id, timeout_s=20, worker=main_worker)
    assert st["status"] == "cancelled", st
    stopped_in = time.monotonic() - t0
    rows = chunk_rows(setup, campaign.id)
    time.sleep(1.5)  # the queued chunks are delivered, and must not run
    assert chunk_rows(setup, campaign.id) == rows
    assert rows < 60
    assert status(setup, campaign.id)["status"] == "cancelled"
    with setup.sessions() as session, pytest.raises(service.CampaignStateError):
        service.cancel_campaign(session, setup.settings, campaign.id)
    print(f"\n[{setup.name}] cancelled {stopped_in:.2f} s after the request, {rows}/60 chunks")


def test_cancel_of_a_queued_campaign_is_immediate(setup: Setup) -> None:
    campaign = create(setup, enqueue=False)
    with setup.sessions() as session:
        service.cancel_campaign(session, setup.settings, campaign.id)
    assert status(setup, campaign.id)["status"] == "cancelled"


# -- redelivery -----------------------------------------------------------------------------
def test_redelivered_chunks_are_stored_once_and_aggregation_is_idempotent(setup: Setup) -> None:
    lost = setup.with_broker("lost")  # nobody consumes it: the test plays the worker
    campaign = create(setup, lost)
    flows.run_chunk(setup.sessions, lost, campaign.id, 0)
    flows.run_chunk(setup.sessions, lost, campaign.id, 0)  # a redelivery
    # Two deliveries of one chunk at the same time: one row, whoever wins.
    with ThreadPoolExecutor(2) as pool:
        list(pool.map(lambda _: flows.run_chunk(setup.sessions, lost, campaign.id, 1), [0, 1]))
    assert chunk_rows(setup, campaign.id) == 2
    for i in (2, 3):
        flows.run_chunk(setup.sessions, lost, campaign.id, i)
    with setup.sessions() as session:
        tasks = session.scalars(
            select(CampaignTask).where(CampaignTask.campaign_id == campaign.id)
        ).all()
        agg = next(t for t in tasks if t.kind == "aggregate")
        assert agg.sent_at is not None  # the last chunk enqueued the aggregation
        assert [t.attempts for t in tasks if t.kind == "chunk" and t.chunk_index == 0] == [1]
    flows.aggregate(setup.sessions, lost, campaign.id)
    path = setup.settings.data_dir / f"campaigns/{campaign.id}/result.json"
    mtime = path.stat().st_mtime_ns
    flows.aggregate(setup.sessions, lost, campaign.id)  # a redelivery: no-op
    assert path.stat().st_mtime_ns == mtime
    assert chunk_rows(setup, campaign.id) == 4
    assert status(setup, campaign.id)["status"] == "succeeded"
    assert_matches_reference(setup, campaign.id)


def _set_task(setup: Setup, campaign_id: int, index: int, **values: Any) -> None:
    with setup.sessions() as session:
        session.execute(
            update(CampaignTask)
            .where(
                CampaignTask.campaign_id == campaign_id,
                CampaignTask.kind == "chunk",
                CampaignTask.chunk_index == index,
            )
            .values(**values)
        )
        session.commit()


def _attempts(setup: Setup, campaign_id: int, index: int) -> int:
    with setup.sessions() as session:
        return int(
            session.scalar(
                select(CampaignTask.attempts).where(
                    CampaignTask.campaign_id == campaign_id,
                    CampaignTask.kind == "chunk",
                    CampaignTask.chunk_index == index,
                )
            )
            or 0
        )


def test_a_duplicate_message_of_a_live_attempt_is_dropped_uncounted(setup: Setup) -> None:
    lost = setup.with_broker("lost")
    campaign = create(setup, lost)
    now = datetime.now(UTC)
    # Chunk 0 is being run by message "first" (it beats), as far as the database knows.
    _set_task(
        setup,
        campaign.id,
        0,
        attempts=1,
        started_at=now,
        heartbeat_at=now,
        attempt_delivery_id="first",
    )
    for duplicate in ("second", "third", "fourth"):  # re-sent by a reaper, say
        flows.run_chunk(setup.sessions, lost, campaign.id, 0, delivery_id=duplicate)
    assert _attempts(setup, campaign.id, 0) == 1 and chunk_rows(setup, campaign.id) == 0
    assert status(setup, campaign.id)["status"] != "failed"
    # The same message delivered again means its attempt died (late acknowledgement): run it.
    flows.run_chunk(setup.sessions, lost, campaign.id, 0, delivery_id="first")
    assert _attempts(setup, campaign.id, 0) == 2 and chunk_rows(setup, campaign.id) == 1
    # A live attempt's silence past the threshold means it died too: another message runs.
    old = now - timedelta(hours=1)
    _set_task(
        setup,
        campaign.id,
        1,
        attempts=1,
        started_at=old,
        heartbeat_at=old,
        attempt_delivery_id="first",
    )
    flows.run_chunk(setup.sessions, lost, campaign.id, 1, delivery_id="second")
    assert _attempts(setup, campaign.id, 1) == 2 and chunk_rows(setup, campaign.id) == 2
    for i in (2, 3):
        flows.run_chunk(setup.sessions, lost, campaign.id, i, delivery_id="first")
    flows.aggregate(setup.sessions, lost, campaign.id, delivery_id="agg")
    assert status(setup, campaign.id)["status"] == "succeeded"
    assert_matches_reference(setup, campaign.id)


def test_reaper_leaves_queued_chunks_alone_while_the_workers_are_busy(setup: Setup) -> None:
    lost = setup.with_broker("lost")
    campaign = create(setup, lost)
    now = datetime.now(UTC)
    long_ago = now - timedelta(hours=1)
    for i in range(4):  # every chunk sent an hour ago
        _set_task(setup, campaign.id, i, sent_at=long_ago)
    # Chunk 0 started and beats: the workers are busy, chunks 1-3 are waiting their turn.
    _set_task(setup, campaign.id, 0, attempts=1, started_at=now, heartbeat_at=now)
    report = scheduled.reap(setup.sessions, lost, stale_after_s=60.0)  # sent where no one runs it
    assert report["chunks_sent"] == 0, report
    # Their messages are in the broker: waiting, not lost, however long ago they were sent and
    # even once chunk 0's attempt is silent (its message back in the queue will run it again).
    _set_task(setup, campaign.id, 0, heartbeat_at=long_ago)
    report = scheduled.reap(setup.sessions, lost, stale_after_s=60.0)
    assert report["chunks_sent"] == 0, report
    # Once the broker has lost them, the silent chunk and the queued ones are sent again.
    with setup.sessions() as session:
        ids = {
            i
            for i in session.scalars(
                select(CampaignTask.celery_task_id).where(
                    CampaignTask.campaign_id == campaign.id, CampaignTask.kind == "chunk"
                )
            )
            if i is not None
        }
    assert delete_messages(lost, ids) == 4  # other tests' messages in "lost" stay
    report = scheduled.reap(setup.sessions, lost, stale_after_s=60.0)
    assert report["chunks_sent"] == 4, report
    assert _attempts(setup, campaign.id, 0) == 1  # sending counts no attempt
    with setup.sessions() as session:
        service.cancel_campaign(session, setup.settings, campaign.id)


# -- the reaper -----------------------------------------------------------------------------
def test_reaper_sends_a_campaign_committed_but_never_sent(
    setup: Setup, main_worker: Worker
) -> None:
    campaign = create(setup, enqueue=False)  # the crash between commit and send
    time.sleep(1.0)
    assert status(setup, campaign.id)["status"] == "queued"
    report = scheduled.reap(setup.sessions, setup.settings, stale_after_s=0.0)
    assert report["chunks_sent"] == 4
    assert wait_for(setup, campaign.id, worker=main_worker)["status"] == "succeeded"
    assert_matches_reference(setup, campaign.id)


def test_reaper_re_enqueues_missing_chunks(setup: Setup, main_worker: Worker) -> None:
    lost = setup.with_broker("lost")  # a broker that lost every message
    campaign = create(setup, lost)
    flows.run_chunk(setup.sessions, lost, campaign.id, 0)
    report = scheduled.reap(setup.sessions, setup.settings, stale_after_s=0.0)
    assert report["chunks_sent"] == 3  # chunk 0 is stored
    assert wait_for(setup, campaign.id, worker=main_worker)["status"] == "succeeded"
    assert_matches_reference(setup, campaign.id)


def test_reaper_enqueues_the_aggregation_of_a_complete_campaign(
    setup: Setup, main_worker: Worker
) -> None:
    lost = setup.with_broker("lost")
    campaign = create(setup, lost)
    for i in range(4):
        flows.run_chunk(setup.sessions, lost, campaign.id, i)  # aggregation sent to "lost"
    assert status(setup, campaign.id)["status"] == "running"
    report = scheduled.reap(setup.sessions, setup.settings, stale_after_s=0.0)
    assert report["chunks_sent"] == 0 and report["aggregations_sent"] == 1
    assert wait_for(setup, campaign.id, worker=main_worker)["status"] == "succeeded"
    assert_matches_reference(setup, campaign.id)


def test_reaper_leaves_live_work_alone(setup: Setup) -> None:
    lost = setup.with_broker("lost")
    campaign = create(setup, lost)
    report = scheduled.reap(setup.sessions, setup.settings, stale_after_s=3600.0)
    assert report["chunks_sent"] == 0 and report["aggregations_sent"] == 0
    with setup.sessions() as session:
        service.cancel_campaign(session, setup.settings, campaign.id)


# -- a chunk that kills its worker process ----------------------------------------------------
def test_a_chunk_that_kills_its_worker_fails_the_campaign_at_the_attempt_limit(
    setup: Setup, start_worker: Callable[..., Worker]
) -> None:
    crash = setup.with_broker("crash")  # only the crashing worker consumes it
    worker = start_worker(
        crash,
        concurrency=2,
        ROADLOAD_TEST_CRASH_AT="campaign.mid_chunk:0",
        ROADLOAD_REAPER_INTERVAL_S="0.25",
        ROADLOAD_REAPER_STALE_S="1",
    )
    t0 = time.monotonic()
    campaign = create(setup, crash)
    st = wait_for(setup, campaign.id, timeout_s=90, worker=worker)
    assert st["status"] == "failed", st
    assert "chunk 0" in st["error"] and "3 attempts" in st["error"], st["error"]
    with setup.sessions() as session:
        attempts = session.scalar(
            select(CampaignTask.attempts).where(
                CampaignTask.campaign_id == campaign.id,
                CampaignTask.kind == "chunk",
                CampaignTask.chunk_index == 0,
            )
        )
        job = session.get(Job, campaign.job_id)
        assert job is not None and job.finished_at is not None
    assert attempts == 3
    assert "WorkerLostError" in worker.text() or "exited" in worker.text()
    print(f"\n[{setup.name}] crash loop failed the campaign in {time.monotonic() - t0:.2f} s")


def test_a_lost_chunk_file_makes_the_chunk_run_again(setup: Setup) -> None:
    lost = setup.with_broker("lost")
    campaign = create(setup, lost)
    for i in range(4):
        flows.run_chunk(setup.sessions, lost, campaign.id, i)
    (setup.settings.data_dir / f"campaigns/{campaign.id}/chunks/00002.npz").unlink()
    flows.aggregate(setup.sessions, lost, campaign.id)
    assert status(setup, campaign.id)["status"] == "running"
    assert chunk_rows(setup, campaign.id) == 3  # the row without its file is forgotten
    flows.run_chunk(setup.sessions, lost, campaign.id, 2)
    flows.aggregate(setup.sessions, lost, campaign.id)
    assert status(setup, campaign.id)["status"] == "succeeded"
    assert_matches_reference(setup, campaign.id)


def test_unknown_inputs_and_finished_campaigns_are_reported(setup: Setup) -> None:
    with setup.sessions() as session:
        with pytest.raises(service.CampaignNotFoundError, match="no region"):
            service.create_campaign(
                session, setup.settings, owner_id=setup.owner_id, region="no-such-region"
            )
        with pytest.raises(service.CampaignNotFoundError):
            service.create_campaign(
                session, setup.settings, owner_id=setup.owner_id, region="A", vehicle_id=10**6
            )
        with pytest.raises(service.CampaignNotFoundError):
            campaign_status(session, 10**6)
    campaign = create(setup, enqueue=False)
    with setup.sessions() as session:
        row = session.get(Campaign, campaign.id)
        assert row is not None
        with pytest.raises(service.CampaignStateError):
            service.load_result(setup.settings, row)
    st = status(setup, campaign.id)
    assert st["status"] == "queued" and st["progress"] == 0.0 and st["chunks_total"] == 4
    with setup.sessions() as session:
        service.cancel_campaign(session, setup.settings, campaign.id)


def test_an_unreachable_broker_leaves_a_queued_campaign_for_the_reaper(
    setup: Setup, main_worker: Worker
) -> None:
    down = setup.settings.model_copy(
        update={"broker_url": f"redis://127.0.0.1:{_free_port()}/0"}  # nothing listens
    )
    t0 = time.monotonic()
    campaign = create(setup, down)
    assert time.monotonic() - t0 < 30
    with setup.sessions() as session:
        sent = session.scalars(
            select(CampaignTask.sent_at).where(CampaignTask.campaign_id == campaign.id)
        ).all()
    assert sent == [None] * 5
    report = scheduled.reap(setup.sessions, setup.settings, stale_after_s=0.0)
    assert report["chunks_sent"] == 4
    assert wait_for(setup, campaign.id, worker=main_worker)["status"] == "succeeded"
