"""The metrics read from the job tables at scrape time (see `roadload_service.metrics`)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from sqlalchemy import Float, and_, case, cast, func, literal_column, or_, select
from sqlalchemy.orm import Session

from roadload_service.campaigns.models import Campaign, CampaignChunk, CampaignTask
from roadload_service.jobs.models import Job, JobStatus, JobUnit
from roadload_service.metrics import UNITS
from roadload_service.settings import Settings

if TYPE_CHECKING:
    from prometheus_client.registry import Collector

JOB_BUCKETS_S = (1.0, 5.0, 15.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1800.0, 3600.0, 7200.0, 14400.0)
"""Histogram buckets of a job's time from submission to its end, s."""

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
"""Prometheus' text exposition format."""


def _seconds_between(session: Session, start: Any, end: Any) -> Any:
    if session.get_bind().dialect.name == "sqlite":
        return (func.julianday(end) - func.julianday(start)) * 86400.0
    return func.extract("epoch", end - start)


_ACTIVE = (JobStatus.QUEUED.value, JobStatus.RUNNING.value)
_TERMINAL = (JobStatus.SUCCEEDED.value, JobStatus.FAILED.value, JobStatus.CANCELLED.value)


def _state(started_at: Any, sent_at: Any) -> Any:
    # Running once an attempt started after the unit's last send; queued otherwise.
    started = and_(started_at.is_not(None), or_(sent_at.is_(None), started_at >= sent_at))
    return case((started, literal_column("'running'")), else_=literal_column("'queued'"))


def unit_counts(session: Session) -> dict[tuple[str, str, str], int]:
    """Count the units of work of active jobs by (kind, unit, state), state queued or running.

    A unit counts until its result is stored: campaigns' units are their `CampaignTask` rows
    (a chunk is done when its `CampaignChunk` exists; the aggregation counts only once sent,
    before that it waits for the chunks, not for a worker); every other kind's are its
    `JobUnit` rows (done when ``finished_at`` is set). An active job of another kind without
    unit rows counts as one unit ``run`` in its job's status.
    """
    counts = {(k, u, s): 0 for k, u in UNITS for s in ("queued", "running")}
    state = _state(CampaignTask.started_at, CampaignTask.sent_at)
    rows = session.execute(
        select(CampaignTask.kind, state, func.count())
        .join(Campaign, Campaign.id == CampaignTask.campaign_id)
        .join(Job, Job.id == Campaign.job_id)
        .outerjoin(
            CampaignChunk,
            and_(
                CampaignTask.kind == "chunk",
                CampaignChunk.campaign_id == CampaignTask.campaign_id,
                CampaignChunk.chunk_index == CampaignTask.chunk_index,
            ),
        )
        .where(
            Job.status.in_(_ACTIVE),
            CampaignChunk.id.is_(None),
            or_(
                CampaignTask.kind == "chunk",
                CampaignTask.sent_at.is_not(None),
                CampaignTask.started_at.is_not(None),
            ),
        )
        .group_by(CampaignTask.kind, state)
    )
    for unit, st, n in rows:
        counts[("campaign", str(unit), str(st))] = int(n)
    others = and_(Job.status.in_(_ACTIVE), Job.kind != "campaign")
    state = _state(JobUnit.started_at, JobUnit.sent_at)
    rows = session.execute(
        select(Job.kind, JobUnit.name, state, func.count())
        .join(Job, Job.id == JobUnit.job_id)
        .where(others, JobUnit.finished_at.is_(None))
        .group_by(Job.kind, JobUnit.name, state)
    )
    for kind, unit, st, n in rows:
        counts[(str(kind), str(unit), str(st))] = int(n)
    has_units = select(JobUnit.id).where(JobUnit.job_id == Job.id).exists()
    rows = session.execute(
        select(Job.kind, Job.status, func.count())
        .where(others, ~has_units)
        .group_by(Job.kind, Job.status)
    )
    for kind, status, n in rows:
        key = (str(kind), "run", str(status))
        counts[key] = counts.get(key, 0) + int(n)
    return counts


@dataclass(frozen=True)
class JobDurations:
    """Finished jobs of one (kind, status): how many, their total duration and bucket counts."""

    count: int
    total_s: float
    buckets: tuple[int, ...]  # cumulative, one per `JOB_BUCKETS_S`


def job_durations(session: Session) -> dict[tuple[str, str], JobDurations]:
    """Return the finished jobs' durations by (kind, status), counted in the database."""
    seconds = cast(_seconds_between(session, Job.created_at, Job.finished_at), Float)
    columns = [func.sum(case((seconds <= bound, 1), else_=0)) for bound in JOB_BUCKETS_S]
    rows = session.execute(
        select(Job.kind, Job.status, func.count(), func.sum(seconds), *columns)
        .where(Job.status.in_(_TERMINAL), Job.finished_at.is_not(None))
        .group_by(Job.kind, Job.status)
    )
    return {
        (str(kind), str(status)): JobDurations(
            int(n), float(total or 0.0), tuple(int(b or 0) for b in buckets)
        )
        for kind, status, n, total, *buckets in rows
    }


class DatabaseCollector:
    """A prometheus-client collector reading the job tables once per scrape."""

    def __init__(self, session: Session) -> None:
        self.session = session

    def describe(self) -> list[Any]:
        """Nothing to describe up front (no query at registration)."""
        return []

    def collect(self) -> Iterable[Any]:
        """Yield the gauges and the job-duration histogram (see the module)."""
        from prometheus_client.core import GaugeMetricFamily, HistogramMetricFamily
        from prometheus_client.utils import floatToGoString

        units = unit_counts(self.session)
        queued = GaugeMetricFamily(
            "roadload_queued_units", "Units of work waiting for a worker.", labels=["kind", "unit"]
        )
        running = GaugeMetricFamily(
            "roadload_running_units", "Units of work being run.", labels=["kind", "unit"]
        )
        for kind, unit in sorted({(k, u) for k, u, _ in units}):
            queued.add_metric([kind, unit], units.get((kind, unit, "queued"), 0))
            running.add_metric([kind, unit], units.get((kind, unit, "running"), 0))
        yield queued
        yield running

        active = GaugeMetricFamily(
            "roadload_active_jobs", "Queued and running jobs.", labels=["kind", "status"]
        )
        found = {
            (str(k), str(s)): int(n)
            for k, s, n in self.session.execute(
                select(Job.kind, Job.status, func.count())
                .where(Job.status.in_(_ACTIVE))
                .group_by(Job.kind, Job.status)
            )
        }
        for kind in sorted({k for k, _ in UNITS} | {k for k, _ in found}):
            for status in _ACTIVE:
                active.add_metric([kind, status], found.get((kind, status), 0))
        yield active

        durations = HistogramMetricFamily(
            "roadload_job_duration_seconds",
            "Finished jobs, from submission to their end, s.",
            labels=["kind", "status"],
        )
        for (kind, status), d in sorted(job_durations(self.session).items()):
            # Bound labels as prometheus-client writes its own ("60.0"), so both kinds match.
            buckets = [
                (floatToGoString(b), n)  # type: ignore[no-untyped-call]
                for b, n in zip(JOB_BUCKETS_S, d.buckets, strict=True)
            ]
            durations.add_metric([kind, status], [*buckets, ("+Inf", d.count)], d.total_s)
        yield durations


def exposition(session: Session, settings: Settings) -> bytes:
    """Return the API's metrics in the text format: the database's, then the workers'.

    The workers' come from ``settings.metrics_dir`` when it is set (same machine); otherwise
    this process's own registry is added (process CPU and memory, and any instruments used
    here).
    """
    from prometheus_client import REGISTRY, CollectorRegistry, generate_latest
    from prometheus_client.multiprocess import MultiProcessCollector

    mine = CollectorRegistry(auto_describe=False)
    collectors: list[Collector] = [DatabaseCollector(session)]
    for collector in collectors:
        mine.register(collector)
    parts = [generate_latest(mine)]
    if settings.metrics_dir is not None and settings.metrics_dir.is_dir():
        workers = CollectorRegistry(auto_describe=False)
        MultiProcessCollector(workers, path=str(settings.metrics_dir))  # type: ignore[no-untyped-call]
        parts.append(generate_latest(workers))
    elif not getattr(_value_class(), "_multiprocess", False):
        parts.append(generate_latest(REGISTRY))
    return b"".join(parts)


def _value_class() -> Any:
    import prometheus_client.values

    return prometheus_client.values.ValueClass
