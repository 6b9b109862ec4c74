"""The study kind on the jobs protocol: the reaper sends what was never sent or whose worker
died, the attempt limit fails a study, and a study run across deaths equals one run straight.

A worker's death is emulated in-process at the kind's fault points (`roadload_service.faults`):
the hook raises out of the task body after the attempt was counted, so nothing after the point
runs and the attempt's heartbeat goes stale, as when ``kill -9`` hits the pool process there.
The reaper looks at a broker of its own (a fresh embedded one): the test's sends at creation
sit in the app's broker, where nothing consumes them.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from datetime import timedelta
from pathlib import Path

import pytest
from fastapi import FastAPI
from sqlalchemy import select, update
from sqlalchemy.orm import Session

from roadload_service.faults import hook
from roadload_service.jobs.broker import waiting_task_ids
from roadload_service.jobs.kinds import KINDS
from roadload_service.jobs.models import Job, JobUnit
from roadload_service.settings import Settings
from roadload_service.studies import flows, scheduled, service
from roadload_service.studies.models import Study
from tests.service.api.conftest import Actor, StrictClient
from tests.service.studies.conftest import SMALL, chunk_indices
from tests.service.studies.test_studies import FACTORS, STUDIES, create


class _Died(Exception):
    """Raised at a fault point: the emulated worker process ends there."""


def _die() -> None:
    raise _Died


class Reaper:
    """Runs the studies' reaper, each run looking at an empty broker of its own.

    As if a worker had taken every message sent before (nothing consumes them here): a unit
    is then judged by its own rows, and what the run sends is what that broker holds.
    """

    def __init__(self, app: FastAPI, settings: Settings, root: Path) -> None:
        self.app, self.settings, self.root, self.runs = app, settings, root, 0
        self.last = settings

    def __call__(self, stale_after_s: float = 60.0) -> dict[str, int]:
        self.runs += 1
        url = f"sqla+sqlite:///{self.root / f'broker{self.runs}.sqlite'}"
        self.last = self.settings.model_copy(update={"broker_url": url})
        return scheduled.reap(self.app.state.sessionmaker, self.last, stale_after_s=stale_after_s)

    def sent(self) -> set[str]:
        """Return the task ids the last run sent."""
        return waiting_task_ids(self.last) or set()


@pytest.fixture
def reaper(app: FastAPI, settings: Settings, tmp_path: Path) -> Reaper:
    return Reaper(app, settings, tmp_path)


def _went_stale(app: FastAPI, unit: JobUnit) -> None:
    """Move a unit's send, start and last beat an hour back: its attempt is long dead."""
    hour = timedelta(hours=1)
    moved = {
        name: getattr(unit, name) - hour
        for name in ("sent_at", "started_at", "heartbeat_at")
        if getattr(unit, name) is not None
    }
    with app.state.sessionmaker() as session:
        session.execute(update(JobUnit).where(JobUnit.id == unit.id).values(**moved))
        session.commit()


def _unit(app: FastAPI, study_id: int, name: str, index: int) -> JobUnit:
    session: Session
    with app.state.sessionmaker() as session:
        unit = session.scalar(
            select(JobUnit)
            .join(Study, Study.job_id == JobUnit.job_id)
            .where(Study.id == study_id, JobUnit.name == name, JobUnit.index == index)
        )
        assert unit is not None
        return unit


def test_the_kind_is_registered_for_the_reaper() -> None:
    assert KINDS["study"] is scheduled.STUDIES
    assert set(scheduled.STUDIES.empty_report()) == {
        "studies",
        "study_chunks_sent",
        "study_aggregations_sent",
        "studies_failed",
        "studies_cancelled",
    }


def test_chunk_units_cover_every_simulating_variants_customers() -> None:
    plan = {
        "variants": [
            {"index": 0, "simulates": True, "settings": {"simulations_per_situation": 5}},
            {"index": 1, "simulates": False, "settings": {"simulations_per_situation": 5}},
            {"index": 2, "simulates": True, "settings": {"simulations_per_situation": 3}},
        ]
    }
    units = scheduled.chunk_units(plan, 2)
    assert [(u.unit_index, u.variant, u.chunk, u.first, u.last) for u in units] == [
        (0, 0, 0, 0, 1),
        (1, 0, 1, 2, 3),
        (2, 0, 2, 4, 4),
        (3, 2, 0, 0, 1),
        (4, 2, 1, 2, 2),
    ]


@pytest.mark.slow  # the reaper at 0 s sends every queued study of the shared database
def test_the_reaper_sends_a_study_committed_but_never_sent(
    app: FastAPI,
    settings: Settings,
    reaper: Reaper,
    engineer: Actor,
    run_inline: Callable[[int], None],
) -> None:
    factory = app.state.sessionmaker
    with factory() as session:
        prepared = service.prepare_study(
            session,
            settings,
            owner_id=engineer.id,
            region="A",
            seed=7,
            settings_overrides=SMALL,
            factors=FACTORS,
            chunk_size=1,
        )
        # The crash between commit and send.
        study = service.create_study(
            session, settings, prepared, owner_id=engineer.id, enqueue=False
        )
        sid = study.id
    indices = chunk_indices(app, sid)
    assert all(_unit(app, sid, scheduled.CHUNK, i).sent_at is None for i in indices)
    # Stale after 0 s: no grace for the creator's send (it died).
    report = reaper(stale_after_s=0.0)
    assert report["study_chunks_sent"] >= len(indices)
    for index in indices:
        unit = _unit(app, sid, scheduled.CHUNK, index)
        assert unit.sent_at is not None and unit.celery_task_id in reaper.sent()
    # The aggregation waits for its chunks: never sent before they are all stored.
    assert _unit(app, sid, scheduled.AGGREGATE, 0).sent_at is None
    run_inline(sid)
    with factory() as session:
        assert service.status_of(session, sid)["status"] == "succeeded"


@pytest.mark.slow  # two studies and five reaper runs: seconds
def test_a_study_whose_workers_die_mid_chunk_and_mid_aggregate_equals_one_run_straight(
    client: StrictClient,
    app: FastAPI,
    settings: Settings,
    reaper: Reaper,
    engineer: Actor,
    run_inline: Callable[[int], None],
) -> None:
    factory = app.state.sessionmaker
    straight = create(client, engineer)
    run_inline(straight["id"])
    study = create(client, engineer)
    sid = study["id"]
    first, *rest = chunk_indices(app, sid)
    with hook("study.mid_chunk", _die), pytest.raises(_Died):
        flows.run_chunk(factory, settings, sid, first)
    dead = _unit(app, sid, scheduled.CHUNK, first)
    assert dead.attempts == 1 and dead.finished_at is None
    # Beating a moment ago: alive, nothing is sent again.
    reaper()
    assert _unit(app, sid, scheduled.CHUNK, first).celery_task_id == dead.celery_task_id
    _went_stale(app, dead)
    assert reaper()["study_chunks_sent"] >= 1
    resent = _unit(app, sid, scheduled.CHUNK, first)
    assert resent.celery_task_id != dead.celery_task_id
    assert resent.celery_task_id in reaper.sent()
    # The message sent again runs the chunk: a second attempt.
    flows.run_chunk(factory, settings, sid, first, delivery_id=resent.celery_task_id)
    assert _unit(app, sid, scheduled.CHUNK, first).attempts == 2
    for index in rest:
        flows.run_chunk(factory, settings, sid, index)
    with hook("study.mid_aggregate", _die), pytest.raises(_Died):
        flows.aggregate(factory, settings, sid)
    _went_stale(app, _unit(app, sid, scheduled.AGGREGATE, 0))
    assert reaper()["study_aggregations_sent"] >= 1
    again = _unit(app, sid, scheduled.AGGREGATE, 0)
    assert again.celery_task_id in reaper.sent()
    flows.aggregate(factory, settings, sid, delivery_id=again.celery_task_id)
    got = client.get(f"{STUDIES}/{sid}", headers=engineer.headers).json()
    assert got["status"] == "succeeded" and got["attempts"] == 2

    def numbers(study_id: int) -> dict[str, object]:
        doc = client.get(f"{STUDIES}/{study_id}/results", headers=engineer.headers).json()
        return {k: v for k, v in doc.items() if k != "provenance"}

    assert numbers(sid) == numbers(straight["id"])
    # A redelivery after success changes nothing.
    path = settings.data_dir / "studies" / str(sid) / "study.json"
    before = path.read_bytes()
    flows.run_chunk(factory, settings, sid, first)
    flows.aggregate(factory, settings, sid)
    assert path.read_bytes() == before
    assert json.loads(before)["provenance"]["study_id"] == sid


def test_a_chunk_that_kills_its_worker_every_time_fails_the_study_at_the_limit(
    client: StrictClient, app: FastAPI, settings: Settings, reaper: Reaper, engineer: Actor
) -> None:
    factory = app.state.sessionmaker
    study = create(client, engineer)
    sid = study["id"]
    first = chunk_indices(app, sid)[0]
    with factory() as session:
        job = session.get(Job, study["job_id"])
        assert job is not None
        limit = job.max_attempts
    for attempt in range(1, limit + 1):
        unit = _unit(app, sid, scheduled.CHUNK, first)
        with hook("study.mid_chunk", _die), pytest.raises(_Died):
            flows.run_chunk(factory, settings, sid, first, delivery_id=unit.celery_task_id)
        dead = _unit(app, sid, scheduled.CHUNK, first)
        assert dead.attempts == attempt
        _went_stale(app, dead)
        reaper()
    got = client.get(f"{STUDIES}/{sid}", headers=engineer.headers).json()
    assert got["status"] == "failed"
    assert f"did not finish in {limit} attempts" in got["error"]
    assert got["error"].startswith("chunk 0 of variant 0 (simulated customers 0–0) did not")
