"""Fault injection for the durability tests: die at a named point (the one mechanism).

A process started with ``ROADLOAD_TEST_CRASH_AT=point[,point...]`` exits at once (``os._exit``,
no cleanup: to the database and broker it looks like ``kill -9``) whenever it reaches one of
those points; ``point:detail`` fires only where the point's detail matches (e.g.
``campaign.mid_chunk:0``, chunk 0 only: a chunk that kills its worker on every attempt). With
``ROADLOAD_TEST_CRASH_MARKERS=DIR`` each point fires once across all processes and restarts:
the first to reach it creates ``DIR/<point>`` and dies; later arrivals find the file and go
on. Without the variables `crash_point` costs one dictionary lookup.

The points, in the order a campaign meets them:

``campaign.after_commit``
    The API committed a new campaign (job, tasks) and has sent none of its chunks.
``campaign.mid_chunk`` (detail: the chunk index)
    A worker started a chunk (attempt counted) and has not read its inputs.
``campaign.before_aggregate_send``
    A worker stored the last chunk and claimed the aggregation, and has not sent it.
``campaign.mid_aggregate``
    A worker started the aggregation (attempt counted) and has not written the result.
``estimation.mid_run``
    A worker started an estimation (attempt counted) and has not stored its result.
``study.mid_chunk`` (detail: the chunk unit's index)
    A worker started a study's chunk unit (attempt counted) and has not read its inputs.
``study.mid_aggregate``
    A worker started a study's aggregation (attempt counted) and has written no result.
``schedule.mid_run``
    A worker started a schedule (attempt counted) and has not read its inputs.

Outside the jobs:

``backup.between_database_and_files``
    ``roadload backup`` has copied the database and copied no file yet.

In-process tests can also run an action of their own at a point (`hook`), e.g. delete a row
there to race the step that follows deterministically.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

log = logging.getLogger(__name__)

CRASH_AT_ENV = "ROADLOAD_TEST_CRASH_AT"
CRASH_MARKERS_ENV = "ROADLOAD_TEST_CRASH_MARKERS"
POINTS = frozenset(
    {
        "campaign.after_commit",
        "campaign.mid_chunk",
        "campaign.before_aggregate_send",
        "campaign.mid_aggregate",
        "estimation.mid_run",
        "study.mid_chunk",
        "study.mid_aggregate",
        "schedule.mid_run",
        "backup.between_database_and_files",
    }
)

_hooks: dict[str, Callable[[], None]] = {}


@contextmanager
def hook(name: str, action: Callable[[], None]) -> Iterator[None]:
    """Run ``action`` each time this process reaches point ``name``, within the block (tests)."""
    if name not in POINTS:
        raise ValueError(f"unknown fault point {name!r}")
    _hooks[name] = action
    try:
        yield
    finally:
        _hooks.pop(name, None)


def crash_point(name: str, detail: str | None = None) -> None:
    """Exit the process here if the environment asks for a crash at ``name`` (see module)."""
    action = _hooks.get(name)
    if action is not None:
        action()
    wanted = os.environ.get(CRASH_AT_ENV)
    if not wanted:
        return
    armed = {p.strip() for p in wanted.split(",")}
    unknown = {a.partition(":")[0] for a in armed} - POINTS
    if unknown:  # a misspelt point would silently never fire, and its test prove nothing
        raise ValueError(f"{CRASH_AT_ENV}: unknown point(s) {', '.join(sorted(unknown))}")
    if name not in armed and (detail is None or f"{name}:{detail}" not in armed):
        return
    markers = os.environ.get(CRASH_MARKERS_ENV)
    if markers:
        try:
            # O_EXCL: of several processes reaching the point, exactly one dies.
            fd = os.open(Path(markers) / name, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return
        os.close(fd)
    log.error(
        "%s=%s: process %s exits at %s (test fault injection)",
        CRASH_AT_ENV,
        wanted,
        os.getpid(),
        name,
    )
    os._exit(1)
