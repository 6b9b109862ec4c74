"""The attempt start and the attempt failure of the job protocol, on the real databases."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TypeVar

import pytest
from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from roadload_service.jobs.models import Job, JobStatus, JobUnit
from roadload_service.jobs.units import Attempt, attempt_failed, start_attempt

T = TypeVar("T")


def _job(sessions: sessionmaker[Session], units: int = 2) -> tuple[int, list[int]]:
    with sessions() as session:
        job = Job(kind="unit-test", status=JobStatus.QUEUED.value)
        session.add(job)
        session.flush()
        rows = [JobUnit(job_id=job.id, name="part", index=i) for i in range(units)]
        session.add_all(rows)
        session.commit()
        return job.id, [r.id for r in rows]


def _start(
    sessions: sessionmaker[Session], job_id: int, unit_id: int, delivery: str
) -> Attempt | None:
    return start_attempt(
        sessions,
        JobUnit,
        job_id,
        unit_id,
        delivery_id=delivery,
        stale_after_s=60.0,
        what=f"part {unit_id}",
        kind="unit-test",
        unit_name="part",
    )


def _together(calls: list[Callable[[], T]]) -> list[T]:
    """Run ``calls`` in threads released at the same moment; return their results in order."""
    barrier = threading.Barrier(len(calls))
    results: list[T | None] = [None] * len(calls)
    errors: list[BaseException] = []

    def run(i: int) -> None:
        barrier.wait()
        try:
            results[i] = calls[i]()
        except BaseException as exc:  # re-raised in the test's thread
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(calls))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    if errors:
        raise errors[0]
    return results  # type: ignore[return-value]


@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)
def test_two_concurrent_deliveries_run_once_and_lose_no_attempt(
    sessions: sessionmaker[Session],
) -> None:
    for _ in range(10):
        job_id, (a, b) = _job(sessions)

        def start(unit: int, delivery: str, job_id: int = job_id) -> Callable[[], Attempt | None]:
            return lambda: _start(sessions, job_id, unit, delivery)

        # Two messages of the same unit at the same moment: exactly one runs, counted once.
        got = _together([start(a, "m1"), start(a, "m2")])
        assert sum(x is not None for x in got) == 1, got
        # Unit b already had an attempt: its second one and unit a's (also its second, after
        # "the first died") race on the job's count; with the job row locked neither is lost.
        with sessions() as session:
            session.execute(update(JobUnit).where(JobUnit.id == b).values(attempts=1))
            session.execute(update(JobUnit).where(JobUnit.id == a).values(heartbeat_at=None))
            session.commit()
        got = _together([start(a, "m3"), start(b, "m4")])
        assert all(x is not None and x.number == 2 for x in got), got
        with sessions() as session:
            job = session.get(Job, job_id)
            assert job is not None and job.attempts == 2 and job.status == "running"
            rows = session.execute(
                select(JobUnit.id, JobUnit.attempts).where(JobUnit.job_id == job_id)
            )
            counts = {unit_id: attempts for unit_id, attempts in rows}
        assert counts == {a: 2, b: 2}


def test_a_failing_input_counts_its_attempt_records_the_error_and_fails_at_the_limit(
    sessions: sessionmaker[Session],
) -> None:
    job_id, (unit, _) = _job(sessions)
    for number in (1, 2, 3):
        attempt = _start(sessions, job_id, unit, f"m{number}")
        assert attempt is not None and attempt.number == number
        failed = attempt_failed(sessions, JobUnit, attempt, "the survey file is missing")
        with sessions() as session:
            job = session.get(Job, job_id)
            row = session.get(JobUnit, unit)
            assert job is not None and row is not None
            # Committed before the inputs were read: the failure rolls nothing back.
            assert row.attempts == number and job.attempts == number
            assert job.error is not None and "the survey file is missing" in job.error
            if number < 3:  # the attempt is over: the reaper resends at once
                assert row.heartbeat_at is None
        assert failed is (number == 3)
    assert job.status == "failed" and "attempt 3 of 3" in (job.error or "")
    assert _start(sessions, job_id, unit, "m4") is None  # a late delivery changes nothing
