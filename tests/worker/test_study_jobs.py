"""Sensitivity studies through real Celery workers, on the embedded and the production setup.

The tasks ``roadload.study.chunk`` and ``roadload.study.aggregate`` on a ``celery worker``
subprocess: a study gives the document `roadload.run_study` computes in-process for the same
seed (``roadload study run``); a pool process killed mid-chunk and again mid-aggregation
(``kill -9`` at the kind's fault points) is repaired by the reaper, and the study still equals
the in-process one, with the killed units attempted twice.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from functools import cache
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select

import roadload
from roadload_service.jobs.models import JobUnit
from roadload_service.settings import Settings
from roadload_service.studies import service
from roadload_service.studies.models import Study
from tests.worker.conftest import Setup, Worker

SEED = 20261216
SMALL = {
    "simulations_per_situation": 2,
    "profile_length_km": 0.5,
    "virtual_customers": 100,
    "bootstrap_replicates": 20,
}
FACTORS: list[dict[str, Any]] = [
    {"name": "usage_concentration", "levels": [5]},
    {"name": "tyre_stiffness_factor", "levels": [1.25]},
]
TERMINAL = ("succeeded", "failed", "cancelled")


@cache
def reference() -> dict[str, Any]:
    """The CLI's study.json for region A, the default vehicle, SMALL, FACTORS and SEED."""
    study = roadload.run_study(
        roadload.reference_region("A"),
        roadload.DEFAULT_VEHICLE,
        roadload.CampaignSettings.from_dict(SMALL),
        SEED,
        [roadload.factor_from_dict(f) for f in FACTORS],
    )
    return study.document


def create(setup: Setup, settings: Settings | None = None) -> int:
    settings = settings or setup.settings
    with setup.sessions() as session:
        prepared = service.prepare_study(
            session,
            settings,
            owner_id=setup.owner_id,
            region="A",
            seed=SEED,
            settings_overrides=SMALL,
            factors=FACTORS,
            chunk_size=1,
        )
        return service.create_study(session, settings, prepared, owner_id=setup.owner_id).id


def wait_for(setup: Setup, study_id: int, worker: Worker, timeout_s: float = 90.0) -> Any:
    t0 = time.monotonic()
    while True:
        with setup.sessions() as session:
            got = service.status_of(session, study_id)
        if got["status"] in TERMINAL:
            return got
        assert time.monotonic() - t0 < timeout_s, f"{got}\n{worker.text()[-3000:]}"
        time.sleep(0.05)


def assert_matches_reference(setup: Setup, study_id: int) -> None:
    with setup.sessions() as session:
        study = session.get(Study, study_id)
        assert study is not None
        doc = service.study_document(session, setup.settings, study)
    ref = reference()
    # Provenance names the runner; every number and the plan are the CLI's.
    assert {k: v for k, v in doc.items() if k != "provenance"} == {
        k: v for k, v in ref.items() if k != "provenance"
    }


def attempts(setup: Setup, study_id: int) -> dict[tuple[str, int], int]:
    with setup.sessions() as session:
        rows = session.execute(
            select(JobUnit.name, JobUnit.index, JobUnit.attempts)
            .join(Study, Study.job_id == JobUnit.job_id)
            .where(Study.id == study_id)
        )
        return {(name, index): n for name, index, n in rows}


@pytest.fixture(scope="module")
def worker(setup: Setup, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Worker]:
    """A concurrency-2 worker on the setup's main broker, for the whole module."""
    w = Worker(setup.settings, 2, tmp_path_factory.mktemp("w") / "study.log", {})
    try:
        w.wait_ready()
        yield w
    finally:
        w.stop()


def test_a_study_on_the_workers_equals_the_in_process_one(setup: Setup, worker: Worker) -> None:
    study_id = create(setup)
    got = wait_for(setup, study_id, worker)
    assert got["status"] == "succeeded", got
    assert got["progress"] == 1.0 and got["profiles_done"] == 2 * 2 * 15
    assert_matches_reference(setup, study_id)
    assert set(attempts(setup, study_id).values()) == {1}


def test_workers_killed_mid_chunk_and_mid_aggregate_leave_the_same_study(
    setup: Setup, start_worker: Callable[..., Worker], tmp_path: Path
) -> None:
    crash = setup.with_broker("study-crash")  # only the crashing worker consumes it
    markers = tmp_path / "markers"
    markers.mkdir()
    worker = start_worker(
        crash,
        concurrency=2,
        # Each point fires once (the markers): chunk unit 1's first attempt and the
        # aggregation's first attempt die as under kill -9.
        ROADLOAD_TEST_CRASH_AT="study.mid_chunk:1,study.mid_aggregate",
        ROADLOAD_TEST_CRASH_MARKERS=str(markers),
        ROADLOAD_REAPER_INTERVAL_S="0.25",
        ROADLOAD_REAPER_STALE_S="1",
    )
    study_id = create(setup, crash)
    got = wait_for(setup, study_id, worker)
    assert got["status"] == "succeeded", f"{got}\n{worker.text()[-3000:]}"
    assert (markers / "study.mid_chunk").exists() and (markers / "study.mid_aggregate").exists()
    assert_matches_reference(setup, study_id)
    tries = attempts(setup, study_id)
    assert tries[("chunk", 1)] == 2 and tries[("aggregate", 0)] == 2, tries
    assert all(n == 1 for key, n in tries.items() if key not in {("chunk", 1), ("aggregate", 0)})
