"""A job kind declared in this test only: two units of work and an aggregation.

The proof that the next kinds (studies, schedules) need no job code of their own: the toy kind
declares its units, their tasks and its aggregation (`UnitKind`), and the protocol does the
rest — the reaper finds its unit whose message the broker lost, sends it again, and the job
finishes with the aggregate of both units.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from roadload_service.jobs.broker import waiting_task_ids
from roadload_service.jobs.files import write_durably
from roadload_service.jobs.flow import add_units, finish, send_new
from roadload_service.jobs.kinds import (
    KINDS,
    UnitKind,
    reap,
    register,
    unit_kind_spec,
    unregister,
)
from roadload_service.jobs.models import Job, JobStatus, JobUnit
from roadload_service.jobs.units import start_attempt
from roadload_service.settings import Settings
from tests.worker.brokers import delete_messages


def _args(session: Session, job: Job, unit: JobUnit) -> tuple[Any, ...]:
    return (job.id, unit.name, unit.index)


TOY = UnitKind(
    name="toy",
    tasks={"part": "roadload.toy.part", "sum": "roadload.toy.sum"},
    args=_args,
    aggregate="sum",
)


@pytest.fixture
def toy_kind() -> Iterator[UnitKind]:
    register(unit_kind_spec(TOY))
    try:
        yield TOY
    finally:
        unregister(TOY.name)


def _part_file(settings: Settings, job_id: int, index: int) -> Path:
    return settings.data_dir / "toy" / str(job_id) / f"part-{index}.json"


def _run(
    sessions: sessionmaker[Session], settings: Settings, job_id: int, name: str, index: int
) -> None:
    """The toy's worker body: one unit of work, or the aggregation, by the protocol alone."""
    with sessions() as session:
        unit = session.scalar(
            select(JobUnit).where(
                JobUnit.job_id == job_id, JobUnit.name == name, JobUnit.index == index
            )
        )
        assert unit is not None
        unit_id, delivery = unit.id, unit.celery_task_id
    attempt = start_attempt(
        sessions,
        JobUnit,
        job_id,
        unit_id,
        delivery_id=delivery,
        stale_after_s=60.0,
        what=f"toy {name} {index}",
        kind=TOY.name,
        unit_name=name,
    )
    assert attempt is not None
    if name == "part":
        value = (index + 1) * 10
        write_durably(
            _part_file(settings, job_id, index), lambda fh: fh.write(json.dumps(value).encode())
        )
        finish(sessions, settings, TOY, attempt, lambda s: None)
    else:
        total = sum(json.loads(_part_file(settings, job_id, i).read_text()) for i in (0, 1))
        write_durably(
            settings.data_dir / "toy" / str(job_id) / "result.json",
            lambda fh: fh.write(json.dumps(total).encode()),
        )
        finish(sessions, settings, TOY, attempt, lambda s: None)


def test_the_reaper_resends_the_toy_kinds_lost_unit_and_the_job_finishes(
    toy_kind: UnitKind,
    migrated_settings: Settings,
    sessions: sessionmaker[Session],
    sqla_broker: str,
) -> None:
    settings = migrated_settings.model_copy(update={"broker_url": sqla_broker})
    assert "toy" in KINDS  # walked by the reaper with the campaigns and estimations
    with sessions() as session:
        job = Job(kind=TOY.name, status=JobStatus.QUEUED.value)  # no schema knows "toy"
        session.add(job)
        session.flush()
        add_units(session, TOY, job, [("part", 0), ("part", 1), ("sum", 0)])
        session.commit()
        job_id = job.id
        assert send_new(session, settings, TOY, job_id) == 2  # the two parts, not the sum
    with sessions() as session:
        units = {
            (u.name, u.index): u
            for u in session.scalars(select(JobUnit).where(JobUnit.job_id == job_id))
        }
    lost_id = units[("part", 1)].celery_task_id
    assert lost_id is not None and lost_id in (waiting_task_ids(settings) or set())

    # Waiting in the broker: the reaper leaves both parts alone, however old their send.
    with sessions() as session:
        hour_ago = datetime.now(UTC) - timedelta(hours=1)
        session.execute(update(JobUnit).where(JobUnit.job_id == job_id).values(sent_at=hour_ago))
        session.commit()
    report = reap(sessions, settings, stale_after_s=1.0)
    assert report["toys"] >= 1 and report["toys_sent"] == 0, report

    _run(sessions, settings, job_id, "part", 0)  # a worker ran part 0 ...
    assert delete_messages(settings, {lost_id}) == 1  # ... and the broker lost part 1
    report = reap(sessions, settings, stale_after_s=1.0)
    assert report["toys_sent"] == 1, report
    with sessions() as session:
        resent = session.scalar(
            select(JobUnit.celery_task_id).where(
                JobUnit.job_id == job_id, JobUnit.name == "part", JobUnit.index == 1
            )
        )
    assert (
        resent is not None and resent != lost_id and resent in (waiting_task_ids(settings) or set())
    )
    report = reap(sessions, settings, stale_after_s=1.0)
    assert report["toys_sent"] == 0, report  # sent once: now it waits in the broker

    _run(sessions, settings, job_id, "part", 1)  # the resent message runs part 1
    with sessions() as session:
        agg = session.scalar(select(JobUnit).where(JobUnit.job_id == job_id, JobUnit.name == "sum"))
        assert agg is not None and agg.sent_at is not None  # the last part sent the aggregation
    _run(sessions, settings, job_id, "sum", 0)
    with sessions() as session:
        done = session.get(Job, job_id)
        assert done is not None and done.status == "succeeded" and done.progress == 1.0
        attempts = list(session.scalars(select(JobUnit.attempts).where(JobUnit.job_id == job_id)))
    assert attempts == [1, 1, 1]
    assert json.loads((settings.data_dir / "toy" / str(job_id) / "result.json").read_text()) == 30
    assert reap(sessions, settings, stale_after_s=1.0).get("toys", 0) == 0  # nothing active
