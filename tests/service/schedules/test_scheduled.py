"""The schedule kind on the jobs protocol: the reaper sends what was never sent or whose worker
died, the attempt limit fails a schedule, and a schedule run after a death equals one run
straight.

A worker's death is emulated in-process at the kind's fault point (``schedule.mid_run``): the
hook raises out of the task body after the attempt was counted, as ``kill -9`` there would.
The reaper looks at a broker of its own (a fresh embedded one), as in the study tests.
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import timedelta
from pathlib import Path

import pytest
from fastapi import FastAPI
from sqlalchemy import select, update

from roadload_service.faults import hook
from roadload_service.jobs.broker import waiting_task_ids
from roadload_service.jobs.kinds import KINDS
from roadload_service.jobs.models import Job, JobUnit
from roadload_service.schedules import flows, scheduled, service
from roadload_service.schedules.models import Schedule
from roadload_service.settings import Settings
from tests.service.api.conftest import Actor, StrictClient
from tests.service.schedules.conftest import Succeeded
from tests.service.schedules.test_schedules import EVENTS, SCHEDULES, create


class _Died(Exception):
    """Raised at the fault point: the emulated worker process ends there."""


def _die() -> None:
    raise _Died


class Reaper:
    """Runs the schedules' reaper, each run looking at an empty broker of its own."""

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


def _unit(app: FastAPI, schedule_id: int) -> JobUnit:
    with app.state.sessionmaker() as session:
        unit: JobUnit | None = session.scalar(
            select(JobUnit)
            .join(Schedule, Schedule.job_id == JobUnit.job_id)
            .where(Schedule.id == schedule_id, JobUnit.name == scheduled.UNIT)
        )
        assert unit is not None
        return unit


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


def test_the_kind_is_registered_for_the_reaper() -> None:
    assert KINDS["schedule"] is scheduled.SCHEDULES
    assert set(scheduled.SCHEDULES.empty_report()) == {
        "schedules",
        "schedules_sent",
        "schedules_failed",
        "schedules_cancelled",
    }


@pytest.mark.slow  # the reaper at 0 s sends every queued schedule of the shared database
def test_the_reaper_sends_a_schedule_committed_but_never_sent(
    app: FastAPI,
    settings: Settings,
    reaper: Reaper,
    engineer: Actor,
    campaign: Succeeded,
    run_inline: Callable[[int], None],
) -> None:
    factory = app.state.sessionmaker
    with factory() as session:
        prepared = service.prepare_schedule(
            session, settings, campaign_id=campaign.id, events=EVENTS
        )
        # The crash between commit and send.
        schedule = service.create_schedule(
            session, settings, prepared, owner_id=engineer.id, enqueue=False
        )
        sid = schedule.id
    assert _unit(app, sid).sent_at is None
    report = reaper(stale_after_s=0.0)
    assert report["schedules_sent"] >= 1
    unit = _unit(app, sid)
    assert unit.sent_at is not None and unit.celery_task_id in reaper.sent()
    run_inline(sid)
    with factory() as session:
        assert service.status_of(session, sid)["status"] == "succeeded"


def test_a_schedule_whose_worker_dies_equals_one_run_straight(
    client: StrictClient,
    app: FastAPI,
    settings: Settings,
    reaper: Reaper,
    engineer: Actor,
    campaign: Succeeded,
    run_inline: Callable[[int], None],
) -> None:
    factory = app.state.sessionmaker
    straight = create(client, engineer, campaign.id)
    run_inline(straight["id"])
    sid = create(client, engineer, campaign.id)["id"]
    with hook("schedule.mid_run", _die), pytest.raises(_Died):
        flows.run_schedule(factory, settings, sid)
    dead = _unit(app, sid)
    assert dead.attempts == 1 and dead.finished_at is None
    # Beating a moment ago: alive, nothing is sent again.
    reaper()
    assert _unit(app, sid).celery_task_id == dead.celery_task_id
    _went_stale(app, dead)
    assert reaper()["schedules_sent"] >= 1
    resent = _unit(app, sid)
    assert resent.celery_task_id != dead.celery_task_id
    assert resent.celery_task_id in reaper.sent()
    flows.run_schedule(factory, settings, sid, delivery_id=resent.celery_task_id)
    got = client.get(f"{SCHEDULES}/{sid}", headers=engineer.headers).json()
    assert got["status"] == "succeeded" and got["attempts"] == 2

    def numbers(schedule_id: int) -> dict[str, object]:
        doc = client.get(f"{SCHEDULES}/{schedule_id}/results", headers=engineer.headers).json()
        # Only the schedule's own id differs.
        doc["campaign"].pop("schedule_id")
        return dict(doc)

    assert numbers(sid) == numbers(straight["id"])


def test_a_schedule_that_kills_its_worker_every_time_fails_at_the_limit(
    client: StrictClient,
    app: FastAPI,
    settings: Settings,
    reaper: Reaper,
    engineer: Actor,
    campaign: Succeeded,
) -> None:
    factory = app.state.sessionmaker
    made = create(client, engineer, campaign.id)
    sid = made["id"]
    with factory() as session:
        job = session.get(Job, made["job_id"])
        assert job is not None
        limit = job.max_attempts
    for attempt in range(1, limit + 1):
        unit = _unit(app, sid)
        with hook("schedule.mid_run", _die), pytest.raises(_Died):
            flows.run_schedule(factory, settings, sid, delivery_id=unit.celery_task_id)
        dead = _unit(app, sid)
        assert dead.attempts == attempt
        _went_stale(app, dead)
        reaper()
    got = client.get(f"{SCHEDULES}/{sid}", headers=engineer.headers).json()
    assert got["status"] == "failed"
    assert f"did not finish in {limit} attempts" in got["error"]
    assert got["error"].startswith("the schedule did not")
