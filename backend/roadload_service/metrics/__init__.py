"""Prometheus metrics of the job machinery, for the API's ``GET /metrics`` and the workers.

Two sources, so that every number has one owner:

* **The database, at scrape time** (any API process answers the same; nothing to lose on a
  restart): units of work queued and running per job kind, active jobs per kind and status,
  and the durations of finished jobs (``created_at`` → ``finished_at``) as a histogram.
* **The worker processes, as they work**: attempts started, the reaper's resends by reason,
  and the duration of each unit of work. Celery's prefork pool runs tasks in forked
  processes, so these use prometheus-client's multiprocess mode: `start_worker_exporter`
  (called in the worker's main process before the pool forks) points
  ``PROMETHEUS_MULTIPROC_DIR`` at a directory of the worker's own and, given
  ``ROADLOAD_WORKER_METRICS_PORT``, serves the sum over its processes there. An API process
  whose ``metrics_dir`` names the same directory (``roadload serve``) adds them to its own
  ``/metrics``.

Names and labels::

    roadload_queued_units{kind,unit}             gauge: units waiting for a worker
    roadload_running_units{kind,unit}            gauge: units an attempt has started
    roadload_active_jobs{kind,status}            gauge: queued and running jobs
    roadload_job_duration_seconds{kind,status}   histogram: finished jobs, creation to end
    roadload_attempts_total{kind,unit}           counter: attempts started by workers
    roadload_reaper_resends_total{kind,unit,reason}  counter: units the reaper sent again
    roadload_unit_duration_seconds{kind,unit,outcome}  histogram: one attempt's run time

``unit`` is ``chunk`` or ``aggregate`` for campaigns, ``run`` for estimations; a resend
``reason`` is one of `RESEND_REASONS`.

prometheus-client chooses between in-process and multiprocess values when it is first
imported, so this package imports it only inside functions: whatever imports this module
first, the worker's choice made in `start_worker_exporter` still holds. This module is what
job code calls (`attempt`, `resend`, `unit_duration`, `timed_unit`); `database` reads the
tables at scrape time and `views` serves ``GET /metrics``.
"""

from __future__ import annotations

import atexit
import logging
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

from roadload_service.settings import Settings

if TYPE_CHECKING:
    from prometheus_client import Counter, Histogram

log = logging.getLogger(__name__)

UNITS: tuple[tuple[str, str], ...] = (
    ("campaign", "chunk"),
    ("campaign", "aggregate"),
    ("estimation", "run"),
)
"""The (job kind, unit of work) pairs of today's kinds, reported zero or not so that their series
never vanish; the units of kinds registered later are reported once they exist."""

RESEND_REASONS = ("never_sent", "lost", "dead")
"""Why the reaper sent a unit again: its send was never recorded (a crash between commit and
send), it was sent and never started within the stale interval (the broker lost it), or an
attempt started and its heartbeat went stale (its worker died)."""

UNIT_OUTCOMES = ("succeeded", "failed", "cancelled")

UNIT_BUCKETS_S = (0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1800.0, 3600.0)
"""Histogram buckets of one unit's run time, s (chunks take seconds to minutes)."""

_MULTIPROC_ENV = "PROMETHEUS_MULTIPROC_DIR"


# -- worker-side instruments ------------------------------------------------------------------
@dataclass(frozen=True)
class _Instruments:
    attempts: Counter
    resends: Counter
    unit_seconds: Histogram


@cache
def _instruments() -> _Instruments:
    from prometheus_client import Counter, Histogram

    return _Instruments(
        attempts=Counter(
            "roadload_attempts", "Attempts of units of work started by workers.", ["kind", "unit"]
        ),
        resends=Counter(
            "roadload_reaper_resends",
            "Units of work the reaper sent again, by reason.",
            ["kind", "unit", "reason"],
        ),
        unit_seconds=Histogram(
            "roadload_unit_duration_seconds",
            "Run time of one attempt of a unit of work, s.",
            ["kind", "unit", "outcome"],
            buckets=UNIT_BUCKETS_S,
        ),
    )


def _check(kind: str, unit: str) -> None:
    # Kinds are registrations (the next ones need no change here); empty labels are mistakes.
    if not kind or not unit:
        raise ValueError(f"a unit of work needs a kind and a name, not {kind!r}/{unit!r}")


def attempt(kind: str, unit: str) -> None:
    """Count an attempt of a unit of work that a worker has started (its attempt counted)."""
    _check(kind, unit)
    _instruments().attempts.labels(kind, unit).inc()


def resend(kind: str, unit: str, reason: str) -> None:
    """Count a unit the reaper has claimed to send again, for ``reason`` (`RESEND_REASONS`)."""
    _check(kind, unit)
    if reason not in RESEND_REASONS:
        raise ValueError(f"unknown resend reason {reason!r}")
    _instruments().resends.labels(kind, unit, reason).inc()


def unit_duration(kind: str, unit: str, seconds: float, outcome: str = "succeeded") -> None:
    """Record how long one attempt of a unit ran, s, and how it ended (`UNIT_OUTCOMES`)."""
    _check(kind, unit)
    if outcome not in UNIT_OUTCOMES:
        raise ValueError(f"unknown outcome {outcome!r}")
    _instruments().unit_seconds.labels(kind, unit, outcome).observe(max(0.0, seconds))


@contextmanager
def timed_unit(kind: str, unit: str) -> Iterator[None]:
    """Time the block as one attempt of a unit: ``succeeded``, or ``failed`` if it raises."""
    began = time.monotonic()
    try:
        yield
    except BaseException:
        unit_duration(kind, unit, time.monotonic() - began, "failed")
        raise
    unit_duration(kind, unit, time.monotonic() - began, "succeeded")


def _empty_dir(directory: Path) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    for path in directory.glob("*.db"):
        path.unlink(missing_ok=True)


def start_worker_exporter(settings: Settings) -> Path | None:
    """Prepare a worker's main process for metrics, before its pool forks.

    Points prometheus-client's multiprocess mode at ``settings.metrics_dir`` (emptied: the
    counters start again with the worker, as Prometheus expects of a restarted target) or, when
    only a port is set, at a private temporary directory removed at exit; with
    ``settings.worker_metrics_port`` it also serves the sum over the worker's processes there.
    Does nothing when neither is set.

    Returns
    -------
    pathlib.Path or None
        The directory in use.
    """
    port = settings.worker_metrics_port
    directory = settings.metrics_dir
    if directory is None and port is None:
        return None
    if directory is None:
        directory = Path(tempfile.mkdtemp(prefix="roadload-metrics-"))
        owner = os.getpid()

        def remove() -> None:
            if os.getpid() == owner:  # not in a forked pool process exiting
                shutil.rmtree(directory, ignore_errors=True)

        atexit.register(remove)
    else:
        _empty_dir(directory)
    os.environ[_MULTIPROC_ENV] = str(directory)
    import prometheus_client.values

    if not getattr(prometheus_client.values.ValueClass, "_multiprocess", False):
        # Imported before this call by something else: the pool's values would stay in each
        # process. Switch now; no instrument exists yet (they are made on first use).
        prometheus_client.values.ValueClass = prometheus_client.values.MultiProcessValue()  # type: ignore[no-untyped-call]
    if port is not None:
        from prometheus_client import CollectorRegistry, start_http_server
        from prometheus_client.multiprocess import MultiProcessCollector

        registry = CollectorRegistry()
        MultiProcessCollector(registry, path=str(directory))  # type: ignore[no-untyped-call]
        start_http_server(port, addr=settings.worker_metrics_host, registry=registry)
        log.info("worker metrics on http://%s:%s/metrics", settings.worker_metrics_host, port)
    return directory
