"""The quick loop's marks: what ``python3 -m pytest -m "not slow"`` leaves out.

A test is ``slow`` when it starts real API, server or worker processes (and kills them),
drives the browser, fuzzes or loads the API, runs on PostgreSQL where SQLite runs it too, or
takes more than about ten seconds on a 2-core machine. Whole directories, files, fixtures and
parameters are marked here, so a new test in them or using them is slow without anyone
remembering to; a single slow test elsewhere carries ``@pytest.mark.slow`` itself. CI
(``.ci/run``) runs everything.
"""

from __future__ import annotations

from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent

SLOW_DIRECTORIES = frozenset({"e2e", "worker"})
"""Real API and worker processes on real brokers: end to end, kills, redelivery, the reaper."""

SLOW_FILES = frozenset(
    {
        "hardening/test_fuzz.py",
        "hardening/test_fuzz_stateful.py",
        "hardening/test_load.py",
    }
)
"""Fuzzing the whole API (minutes per backend) and the load test."""

SLOW_FIXTURES = frozenset({"browser", "procs", "pg_urls"})
"""``browser``: headless chromium (tests/frontend); ``procs``: real ``roadload`` server, API
and worker processes (tests/cli); ``pg_urls``: whole PostgreSQL databases created and dropped
for the PostgreSQL twins of the CLI's backup tests (their SQLite twins stay in the loop)."""


SLOW_PARAMETERS = {"backend": "postgresql"}
"""The PostgreSQL half of the tests run on both databases (``tests/service/conftest.py``'s
``backend``): the quick loop runs them on SQLite only, CI on both. They are about a third of
the time of what is left when the suites above are out; without them the loop keeps every
test's logic and fits its two minutes on two cores."""


def is_slow(item: pytest.Item) -> bool:
    """Return whether ``item`` belongs to the slow suites by place, fixtures or parameters."""
    try:
        where = item.path.resolve().relative_to(TESTS).as_posix()
    except ValueError:  # a test outside tests/ (none today)
        return False
    callspec = getattr(item, "callspec", None)
    params = callspec.params if callspec is not None else {}
    return (
        where.split("/", 1)[0] in SLOW_DIRECTORIES
        or where in SLOW_FILES
        or not SLOW_FIXTURES.isdisjoint(getattr(item, "fixturenames", ()))
        or any(params.get(name) == value for name, value in SLOW_PARAMETERS.items())
    )


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects by the marks
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark the slow suites ``slow``."""
    for item in items:
        if is_slow(item):
            item.add_marker(pytest.mark.slow)
