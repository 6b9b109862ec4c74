"""The worker's task bodies: a unit past the soft time limit fails its job, naming the unit."""

from __future__ import annotations

from typing import Any

import pytest
from celery.exceptions import SoftTimeLimitExceeded

from roadload_worker import tasks
from roadload_worker.app import worker_settings


def test_a_unit_past_the_soft_time_limit_fails_its_job(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tasks, "sessions", lambda: "sessions")
    monkeypatch.setattr(tasks, "get_settings", lambda: "settings")
    calls: list[tuple[Any, ...]] = []

    def run(*args: Any, **kwargs: Any) -> None:
        calls.append(("run", args, kwargs))
        raise SoftTimeLimitExceeded()

    def fail(session_factory: Any, job_id: int, error: str) -> None:
        calls.append(("fail", session_factory, job_id, error))

    tasks._bounded(run, fail, 7, 3, what="chunk 3", hint="; use a smaller chunk size")
    (_, args, kwargs), failed = calls
    assert args == ("sessions", "settings", 7, 3)
    assert kwargs["stale_after_s"] == worker_settings.reaper_stale_s
    limit = worker_settings.task_soft_time_limit_s
    assert failed == (
        "fail",
        "sessions",
        7,
        f"chunk 3 exceeded the time limit of {limit:g} s; use a smaller chunk size",
    )


def test_a_unit_within_the_limit_fails_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tasks, "sessions", lambda: "sessions")
    monkeypatch.setattr(tasks, "get_settings", lambda: "settings")
    ran: list[int] = []

    def fail(*_: Any) -> None:
        raise AssertionError("a finished unit must not fail its job")

    tasks._bounded(lambda *a, **k: ran.append(a[2]), fail, 5, what="the aggregation")
    assert ran == [5]
