"""Fault injection for the durability tests: die at a named point, once.

A process started with ``ROADLOAD_TEST_CRASH_AT=point[,point...]`` exits at once (``os._exit``,
no cleanup: to the database and broker it looks like ``kill -9``) the first time it reaches one
of those points. With ``ROADLOAD_TEST_CRASH_MARKERS=DIR`` each point fires once across all
processes and restarts: the first to reach it creates ``DIR/<point>`` and dies; later arrivals
find the file and go on. Without the variables `crash_point` costs one dictionary lookup.

The points, in the order a campaign meets them:

``campaign.after_commit``
    The API committed a new campaign (job, tasks) and has sent none of its chunks.
``campaign.before_aggregate_send``
    A worker stored the last chunk and claimed the aggregation, and has not sent it.
``campaign.mid_aggregate``
    A worker started the aggregation (attempt counted) and has not written the result.
``estimation.mid_run``
    A worker started an estimation (attempt counted) and has not stored its result.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

log = logging.getLogger(__name__)

CRASH_AT_ENV = "ROADLOAD_TEST_CRASH_AT"
CRASH_MARKERS_ENV = "ROADLOAD_TEST_CRASH_MARKERS"
POINTS = frozenset(
    {
        "campaign.after_commit",
        "campaign.before_aggregate_send",
        "campaign.mid_aggregate",
        "estimation.mid_run",
    }
)


def crash_point(name: str) -> None:
    """Exit the process here if the environment asks for a crash at ``name`` (see module)."""
    wanted = os.environ.get(CRASH_AT_ENV)
    if not wanted:
        return
    armed = {p.strip() for p in wanted.split(",")}
    unknown = armed - POINTS
    if unknown:  # a misspelt point would silently never fire, and its test prove nothing
        raise ValueError(f"{CRASH_AT_ENV}: unknown point(s) {', '.join(sorted(unknown))}")
    if name not in armed:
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
