"""Campaigns as background jobs: creation, chunk execution, aggregation, status, the reaper.

The flow (ARCHITECTURE.md, Jobs):

1. `create_campaign` validates, resolves, commits a queued `Job`, the `Campaign` and its task
   plan (one `CampaignTask` per chunk of customers plus one for the aggregation), *then* sends
   every chunk by name and records ``sent_at``. A crash between the commit and the send leaves
   ``sent_at`` NULL, which the reaper repairs.
2. `run_chunk` (a worker) simulates one chunk's customers, writes the arrays to a file and
   inserts the chunk's `CampaignChunk` row once (unique key). Completion is decided from the
   distinct chunk rows present; the chunk that completes the set enqueues the aggregation,
   claimed by a conditional update so it is sent once.
3. `aggregate` merges the chunk files, builds the result with `roadload.build_result` and
   marks the job succeeded.
4. `reap` reconciles the database with reality: never-sent tasks are sent, tasks with no live
   attempt are re-sent, attempts are counted and a task over the limit fails the campaign.

A chunk's random draws depend only on the seed and its customers' indices, so whatever the
chunking, the redeliveries or the number of workers, the result equals ``roadload campaign run``.
"""

from __future__ import annotations

import json
import logging
import math
import os
import secrets
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from kombu.exceptions import KombuError
from sqlalchemy import case, func, select, update
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.orm import Session, sessionmaker

# Every table, so relationships and foreign keys to users, vehicles... resolve in a worker
# process that imports nothing else of the service.
import roadload_service.models  # noqa: F401
from roadload import (
    DEFAULT_VEHICLE,
    N_SITUATIONS,
    CampaignCancelled,
    CampaignSettings,
    RegionDataset,
    SimulationBlock,
    build_result,
    simulate_customers,
)
from roadload import Vehicle as CoreVehicle
from roadload_service.campaigns.models import (
    Campaign,
    CampaignChunk,
    CampaignTask,
    CampaignTaskKind,
)
from roadload_service.campaigns.storage import (
    chunk_relpath,
    read_chunk,
    result_relpath,
    write_chunk,
)
from roadload_service.datasets.models import DatasetVersion, Region
from roadload_service.datasets.service import NotFoundError, get_version, load_version
from roadload_service.db import run_transaction, utcnow
from roadload_service.faults import crash_point
from roadload_service.jobs import service as jobs
from roadload_service.jobs.models import Job, JobKind, JobStatus
from roadload_service.jobs.queue import TASK_AGGREGATE, TASK_CHUNK, send_task
from roadload_service.settings import Settings
from roadload_service.vehicles.models import Vehicle as VehicleRow

log = logging.getLogger(__name__)

SessionFactory = sessionmaker[Session]

DEFAULT_STALE_AFTER_S = 120.0
"""A task whose last sign of life (send or heartbeat) is older than this counts as dead."""

MAX_DEFAULT_CHUNKS = 64
"""Chunks of a campaign when no chunk size is given: enough to keep many workers busy, few
enough that per-task overhead (a few database round trips) stays negligible."""

BROKER_ERRORS: tuple[type[BaseException], ...] = (KombuError, OSError)
"""What a send raises when the broker is unreachable (after kombu's own retries)."""

CRASH_CHUNK_ENV = "ROADLOAD_TEST_CRASH_CHUNK"
"""Test-only fault injection, off by default: when this environment variable holds a chunk
index, `run_chunk` kills its own process (``os._exit(1)``) after counting the attempt of that
chunk, as a segfaulting or OOM-killed worker would. Used by the attempt-limit tests only."""


class CampaignInputError(ValueError):
    """The campaign's settings, vehicle or sizes are invalid (a user-readable message)."""


class CampaignNotFoundError(LookupError):
    """No campaign (or dataset version, region or vehicle it names) with that id."""


class CampaignStateError(jobs.JobStateError):
    """The campaign is not in a status that allows the operation (an HTTP 409)."""


# -- small helpers ------------------------------------------------------------------------------
# Every unit of work of a worker is short and retried as a whole (db.run_transaction).
_transaction = run_transaction


def _get_campaign(session: Session, campaign_id: int) -> Campaign:
    campaign = session.get(Campaign, campaign_id)
    if campaign is None:
        raise CampaignNotFoundError(f"no campaign {campaign_id}")
    return campaign


def _get_job(session: Session, campaign: Campaign) -> Job:
    job = session.get(Job, campaign.job_id) if campaign.job_id is not None else None
    if job is None:
        raise CampaignStateError(f"campaign {campaign.id} has no job")
    return job


def _chunk_tasks(session: Session, campaign_id: int) -> list[CampaignTask]:
    return list(
        session.scalars(
            select(CampaignTask)
            .where(
                CampaignTask.campaign_id == campaign_id,
                CampaignTask.kind == CampaignTaskKind.CHUNK.value,
            )
            .order_by(CampaignTask.chunk_index)
        )
    )


def _task(session: Session, campaign_id: int, kind: CampaignTaskKind, index: int) -> CampaignTask:
    task = session.scalar(
        select(CampaignTask)
        .where(
            CampaignTask.campaign_id == campaign_id,
            CampaignTask.kind == kind.value,
            CampaignTask.chunk_index == index,
        )
        .with_for_update()
    )
    if task is None:
        raise CampaignStateError(f"campaign {campaign_id} has no {kind.value} task {index}")
    return task


def _done_chunks(session: Session, campaign_id: int) -> set[int]:
    return set(
        session.scalars(
            select(CampaignChunk.chunk_index).where(CampaignChunk.campaign_id == campaign_id)
        )
    )


@dataclass(frozen=True)
class _Inputs:
    dataset: RegionDataset
    vehicle: CoreVehicle
    settings: CampaignSettings
    seed: int


def _inputs(session: Session, settings: Settings, campaign: Campaign) -> _Inputs:
    version = session.get(DatasetVersion, campaign.dataset_version_id)
    if version is None:
        raise CampaignStateError(f"campaign {campaign.id}: its dataset version is gone")
    return _Inputs(
        dataset=load_version(version, settings.data_dir),
        vehicle=CoreVehicle.from_dict(campaign.vehicle_snapshot),
        settings=CampaignSettings.from_dict(campaign.settings),
        seed=int(campaign.seed),
    )


def chunk_plan(n: int, chunk_size: int) -> list[tuple[int, int]]:
    """Return the inclusive customer ranges of chunks of ``chunk_size`` over customers 0..n−1."""
    return [(a, min(a + chunk_size, n) - 1) for a in range(0, n, chunk_size)]


def default_chunk_size(n: int) -> int:
    """Return the chunk size used when none is given: at most `MAX_DEFAULT_CHUNKS` chunks."""
    return max(1, math.ceil(n / MAX_DEFAULT_CHUNKS))


# -- creation -----------------------------------------------------------------------------------
def _resolve_version(
    session: Session,
    region: str | None,
    region_id: int | None,
    dataset_version_id: int | None,
) -> DatasetVersion:
    if dataset_version_id is not None:
        version = session.get(DatasetVersion, dataset_version_id)
        if version is None:
            raise CampaignNotFoundError(f"no dataset version {dataset_version_id}")
        if region_id is not None and version.region_id != region_id:
            raise CampaignInputError(
                f"dataset version {dataset_version_id} is not a version of region {region_id}"
            )
        if region is not None and version.region.name != region:
            raise CampaignInputError(
                f"dataset version {dataset_version_id} is not a version of region {region!r}"
            )
        return version
    if region_id is not None:
        row = session.get(Region, region_id)
        if row is None:
            raise CampaignNotFoundError(f"no region {region_id}")
        region = row.name
    if region is None:
        raise CampaignInputError("give a region or a dataset version")
    try:
        return get_version(session, region)
    except NotFoundError as exc:
        raise CampaignNotFoundError(str(exc)) from None


def _base_vehicle(session: Session, vehicle_id: int | None, owner_id: int) -> CoreVehicle:
    if vehicle_id is None:
        return DEFAULT_VEHICLE
    row = session.get(VehicleRow, vehicle_id)
    # Someone else's private vehicle is reported as missing, not as forbidden: its existence
    # is not the caller's business.
    if row is None or row.owner_id not in (None, owner_id):
        raise CampaignNotFoundError(f"no vehicle {vehicle_id}")
    try:
        return row.to_core()
    except ValueError as exc:
        raise CampaignInputError(f"vehicle {vehicle_id}: {exc}") from None


def create_campaign(
    session: Session,
    settings: Settings,
    *,
    owner_id: int,
    region: str | None = None,
    region_id: int | None = None,
    dataset_version_id: int | None = None,
    vehicle_id: int | None = None,
    vehicle_overrides: dict[str, Any] | None = None,
    seed: int | None = None,
    settings_overrides: Mapping[str, Any] | None = None,
    chunk_size: int | None = None,
    parent_campaign_id: int | None = None,
    name: str = "",
    enqueue: bool = True,
) -> Campaign:
    """Validate and store a campaign, commit, then enqueue its chunks.

    Parameters
    ----------
    session : sqlalchemy.orm.Session
        Committed by this call (the commit precedes the send, so a worker always finds the rows).
    settings : Settings
        Data directory, broker and size limits.
    owner_id : int
        The user the campaign belongs to.
    region, region_id, dataset_version_id
        The inputs: an explicit dataset version, or the latest version of a region (by name or
        id). The version used is recorded.
    vehicle_id : int, optional
        A shared vehicle or one of the owner's; default: roadload's default vehicle.
    vehicle_overrides : dict, optional
        Parameter values by vehicle.json key and/or ``tyre_stiffness_factor``; the effective
        vehicle is snapshotted into the campaign.
    seed : int, optional
        Campaign seed >= 0; a random one is drawn (and recorded) when omitted.
    settings_overrides : mapping, optional
        Campaign settings by their canonical METHOD.md names; the region-dependent defaults are
        resolved and the resolved settings stored.
    chunk_size : int, optional
        Simulated customers per chunk (default: `default_chunk_size`). The result does not
        depend on it.
    parent_campaign_id : int, optional
        The campaign this one is a variant of.
    name : str
        Free label.
    enqueue : bool
        False stores everything but sends nothing (``sent_at`` stays NULL), as after a crash
        between commit and send; `reap` sends it later. Tests use it.

    Returns
    -------
    Campaign
        With its job queued and, when ``enqueue``, every chunk sent.

    Raises
    ------
    CampaignInputError
        Invalid settings, vehicle overrides, seed, chunk size, or sizes above the service limits.
    CampaignNotFoundError
        The region, version, vehicle or parent does not exist.
    """
    version = _resolve_version(session, region, region_id, dataset_version_id)
    base = _base_vehicle(session, vehicle_id, owner_id)
    if parent_campaign_id is not None and session.get(Campaign, parent_campaign_id) is None:
        raise CampaignNotFoundError(f"no campaign {parent_campaign_id}")
    return _create(
        session,
        settings,
        owner_id=owner_id,
        version=version,
        base_vehicle=base,
        vehicle_id=vehicle_id,
        vehicle_overrides=vehicle_overrides,
        seed=seed,
        settings_overrides=settings_overrides,
        chunk_size=chunk_size,
        parent_id=parent_campaign_id,
        name=name,
        enqueue=enqueue,
    )


def _create(
    session: Session,
    settings: Settings,
    *,
    owner_id: int,
    version: DatasetVersion,
    base_vehicle: CoreVehicle,
    vehicle_id: int | None,
    vehicle_overrides: Mapping[str, Any] | None,
    seed: int | None,
    settings_overrides: Mapping[str, Any] | None,
    chunk_size: int | None,
    parent_id: int | None,
    name: str,
    enqueue: bool,
) -> Campaign:
    dataset = load_version(version, settings.data_dir)
    overrides = dict(vehicle_overrides or {})
    try:
        resolved = CampaignSettings.from_dict(dict(settings_overrides or {})).resolved(
            surveyed_customers=dataset.surveyed_customers,
            has_survey_rows=dataset.survey_rows is not None,
        )
        effective = base_vehicle.with_overrides(overrides) if overrides else base_vehicle
    except (ValueError, TypeError) as exc:
        raise CampaignInputError(str(exc)) from None
    n = resolved.simulations_per_situation
    m = int(resolved.virtual_customers or 0)
    if n > settings.max_simulations_per_situation:
        raise CampaignInputError(
            f"simulations_per_situation must be at most {settings.max_simulations_per_situation}"
            f" on this service (got {n})"
        )
    if m > settings.max_virtual_customers:
        raise CampaignInputError(
            f"virtual_customers must be at most {settings.max_virtual_customers} on this service"
            f" (got {m})"
        )
    if seed is None:
        # 63 bits: fits PostgreSQL's signed BIGINT, and numpy accepts any non-negative int.
        seed = secrets.randbits(63)
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**63:
        raise CampaignInputError(f"seed must be a whole number from 0 to 2**63-1, got {seed!r}")
    size = default_chunk_size(n) if chunk_size is None else chunk_size
    if not isinstance(size, int) or isinstance(size, bool) or size < 1:
        raise CampaignInputError(f"chunk_size must be a whole number >= 1, got {chunk_size!r}")
    plan = chunk_plan(n, size)

    job = Job(kind=JobKind.CAMPAIGN.value, status=JobStatus.QUEUED.value, owner_id=owner_id)
    session.add(job)
    session.flush()
    campaign = Campaign(
        name=name,
        owner_id=owner_id,
        dataset_version_id=version.id,
        vehicle_id=vehicle_id,
        vehicle_snapshot=effective.to_dict(),
        vehicle_overrides=overrides,
        settings=resolved.to_dict(),
        seed=seed,
        job_id=job.id,
        chunk_count=len(plan),
        parent_id=parent_id,
    )
    session.add(campaign)
    session.flush()
    for index, (first, last) in enumerate(plan):
        session.add(
            CampaignTask(
                campaign_id=campaign.id,
                kind=CampaignTaskKind.CHUNK.value,
                chunk_index=index,
                first_customer=first,
                last_customer=last,
            )
        )
    session.add(
        CampaignTask(
            campaign_id=campaign.id,
            kind=CampaignTaskKind.AGGREGATE.value,
            chunk_index=0,
            first_customer=0,
            last_customer=n - 1,
        )
    )
    # Commit before sending: a worker that picks a chunk up must find its rows.
    session.commit()
    crash_point("campaign.after_commit")
    if enqueue:
        sent: dict[int, str] = {}
        for index in range(len(plan)):
            try:
                sent[index] = send_task(settings, TASK_CHUNK, campaign.id, index)
            except BROKER_ERRORS as exc:
                # The campaign is committed: the reaper sends what is left once the broker is
                # back. The caller gets a queued campaign, not an error.
                log.warning(
                    "campaign %s: broker unavailable (%s); the reaper will send", campaign.id, exc
                )
                break
        if sent:
            _record_sent(session, campaign.id, job.id, sent)
    return campaign


def _record_sent(session: Session, campaign_id: int, job_id: int, sent: dict[int, str]) -> None:
    """Record the sends of a new campaign's chunks, all in one short transaction.

    One transaction, not one per chunk: with SQLite's single writer a transaction per message
    queued the request behind every worker commit. A crash before this commit leaves the
    tasks unsent in the database although their messages are queued; the reaper then sends
    them again, and the copies are dropped as duplicates or as done.
    """
    now = utcnow()
    task_ids = case(
        *((CampaignTask.chunk_index == index, task_id) for index, task_id in sent.items()),
        else_=CampaignTask.celery_task_id,
    )
    for attempt in range(30):
        try:
            session.execute(
                update(CampaignTask)
                .where(
                    CampaignTask.campaign_id == campaign_id,
                    CampaignTask.kind == CampaignTaskKind.CHUNK.value,
                    CampaignTask.chunk_index.in_(list(sent)),
                )
                .values(sent_at=now, celery_task_id=task_ids)
                .execution_options(synchronize_session=False)
            )
            session.execute(
                update(Job)
                .where(Job.id == job_id, Job.sent_at.is_(None))
                .values(sent_at=now)
                .execution_options(synchronize_session=False)
            )
            session.commit()
            return
        except OperationalError:
            session.rollback()
            if attempt == 29:
                raise
            time.sleep(min(0.5, 0.02 * 2**attempt))


def create_variant(
    session: Session,
    settings: Settings,
    campaign_id: int,
    *,
    owner_id: int,
    vehicle_overrides: dict[str, Any] | None = None,
    vehicle_id: int | None = None,
    name: str = "",
    enqueue: bool = True,
) -> Campaign:
    """Create a variant of a campaign: same seed, dataset version, settings and chunking.

    The same seed gives the same roads and speeds (common random numbers, METHOD.md §6), so the
    difference between the two results is due to the vehicle change alone.

    Parameters
    ----------
    campaign_id : int
        The parent campaign.
    owner_id : int
        Owner of the variant.
    vehicle_overrides : dict, optional
        Applied to ``vehicle_id``'s vehicle when given, else to the parent's *effective* vehicle
        (its snapshot, parent overrides included), e.g. ``{"tyre_stiffness_factor": 1.25}``.
    vehicle_id : int, optional
        Another vehicle to run the same roads with.

    Raises
    ------
    CampaignNotFoundError, CampaignInputError
        As for `create_campaign`.
    """
    parent = _get_campaign(session, campaign_id)
    version = session.get(DatasetVersion, parent.dataset_version_id)
    if version is None:
        raise CampaignNotFoundError(f"campaign {campaign_id}: its dataset version is gone")
    if vehicle_id is not None:
        base = _base_vehicle(session, vehicle_id, owner_id)
    else:
        base = CoreVehicle.from_dict(parent.vehicle_snapshot)
    n = int(parent.settings["simulations_per_situation"])
    return _create(
        session,
        settings,
        owner_id=owner_id,
        version=version,
        base_vehicle=base,
        vehicle_id=vehicle_id if vehicle_id is not None else parent.vehicle_id,
        vehicle_overrides=vehicle_overrides,
        seed=int(parent.seed),
        settings_overrides=parent.settings,
        chunk_size=math.ceil(n / parent.chunk_count),
        parent_id=parent.id,
        name=name,
        enqueue=enqueue,
    )


# -- status, cancel, result ---------------------------------------------------------------------
def cancel_campaign(session: Session, settings: Settings, campaign_id: int) -> Campaign:
    """Ask a campaign to stop; workers notice between situations.

    A campaign no worker has started is cancelled at once; a running one turns cancelled when
    its running chunks notice the flag (within one situation), and no further chunk runs.

    Raises
    ------
    CampaignNotFoundError
        No such campaign.
    CampaignStateError
        It has already finished (succeeded, failed or cancelled).
    """
    campaign = _get_campaign(session, campaign_id)
    job = _get_job(session, campaign)
    try:
        jobs.request_cancel(session, job)
    except jobs.JobStateError as exc:
        raise CampaignStateError(f"campaign {campaign_id}: {exc}") from None
    session.commit()
    session.refresh(job)
    return campaign


@dataclass(frozen=True)
class _ChunkState:
    """What the progress of one chunk needs from its task row."""

    chunk_index: int
    first_customer: int
    last_customer: int
    progress: float


def _fraction(campaign: Campaign, done: set[int], chunks: list[_ChunkState]) -> float:
    n = int(campaign.settings["simulations_per_situation"])
    customers = 0.0
    for task in chunks:
        size = task.last_customer - task.first_customer + 1
        customers += size * (1.0 if task.chunk_index in done else task.progress)
    return min(1.0, customers / max(n, 1))


def _chunk_states(session: Session, campaign_ids: list[int]) -> dict[int, list[_ChunkState]]:
    """Return the chunk task states of several campaigns in one query."""
    states: dict[int, list[_ChunkState]] = {i: [] for i in campaign_ids}
    rows = session.execute(
        select(
            CampaignTask.campaign_id,
            CampaignTask.chunk_index,
            CampaignTask.first_customer,
            CampaignTask.last_customer,
            CampaignTask.progress,
        ).where(
            CampaignTask.campaign_id.in_(campaign_ids),
            CampaignTask.kind == CampaignTaskKind.CHUNK.value,
        )
    )
    for cid, index, first, last, progress in rows:
        states[cid].append(_ChunkState(index, first, last, progress))
    return states


def _done_chunk_sets(session: Session, campaign_ids: list[int]) -> dict[int, set[int]]:
    """Return the stored chunk indices of several campaigns in one query."""
    done: dict[int, set[int]] = {i: set() for i in campaign_ids}
    rows = session.execute(
        select(CampaignChunk.campaign_id, CampaignChunk.chunk_index).where(
            CampaignChunk.campaign_id.in_(campaign_ids)
        )
    )
    for cid, index in rows:
        done[cid].add(index)
    return done


def _simulated_fraction(session: Session, campaign: Campaign) -> tuple[float, int]:
    done = _done_chunk_sets(session, [campaign.id])[campaign.id]
    chunks = _chunk_states(session, [campaign.id])[campaign.id]
    return _fraction(campaign, done, chunks), len(done)


def campaign_status(session: Session, campaign_id: int) -> dict[str, Any]:
    """Return the campaign's status as the API and dashboard show it.

    Returns
    -------
    dict
        ``status`` (queued, running, succeeded, failed, cancelled), ``progress`` in [0, 1]
        (fraction of simulated customers done; 1 once succeeded), ``chunks_done``,
        ``chunks_total``, ``eta_s`` (None unless running with some progress), ``error``,
        ``attempts``, ``cancel_requested`` and the ``created_at``, ``started_at``,
        ``heartbeat_at``, ``finished_at`` timestamps (aware UTC datetimes or None).

    Raises
    ------
    CampaignNotFoundError
        No such campaign.
    """
    campaign = _get_campaign(session, campaign_id)
    job = _get_job(session, campaign)
    progress, chunks_done = _simulated_fraction(session, campaign)
    return _status(campaign, job, progress, chunks_done)


def campaign_statuses(
    session: Session, campaigns: list[tuple[Campaign, Job]]
) -> dict[int, dict[str, Any]]:
    """Return `campaign_status` of several campaigns (with their jobs) in two queries.

    A succeeded campaign's progress is 1 whatever its chunks say: only the others have their
    chunk states read.
    """
    unfinished = [c.id for c, job in campaigns if job.status != JobStatus.SUCCEEDED.value]
    done = _done_chunk_sets(session, [c.id for c, _ in campaigns])
    chunks = _chunk_states(session, unfinished) if unfinished else {}
    out = {}
    for campaign, job in campaigns:
        states = chunks.get(campaign.id)
        progress = _fraction(campaign, done[campaign.id], states) if states is not None else 1.0
        out[campaign.id] = _status(campaign, job, progress, len(done[campaign.id]))
    return out


def _status(campaign: Campaign, job: Job, progress: float, chunks_done: int) -> dict[str, Any]:
    if job.status == JobStatus.SUCCEEDED.value:
        progress = 1.0
    eta: float | None = None
    if job.status == JobStatus.RUNNING.value and job.started_at is not None and progress > 0:
        elapsed = (utcnow() - job.started_at).total_seconds()
        eta = max(0.0, elapsed * (1.0 - progress) / progress)
    return {
        "campaign_id": campaign.id,
        "job_id": job.id,
        "status": job.status,
        "progress": progress,
        "chunks_done": chunks_done,
        "chunks_total": campaign.chunk_count,
        "eta_s": eta,
        "error": job.error,
        "attempts": job.attempts,
        "cancel_requested": job.cancel_requested,
        "created_at": job.created_at,
        "started_at": job.started_at,
        "heartbeat_at": job.heartbeat_at,
        "finished_at": job.finished_at,
    }


def load_result(settings: Settings, campaign: Campaign) -> dict[str, Any]:
    """Return the campaign's result.json document (the CLI's format).

    Raises
    ------
    CampaignStateError
        The campaign has not succeeded (no result yet).
    """
    if campaign.result_path is None:
        raise CampaignStateError(f"campaign {campaign.id} has no result (it has not succeeded)")
    doc: dict[str, Any] = json.loads((settings.data_dir / campaign.result_path).read_text("utf-8"))
    return doc


def fail_campaign(session_factory: SessionFactory, campaign_id: int, error: str) -> None:
    """Fail a campaign's job with a readable ``error`` (no-op if it has finished)."""

    def work(session: Session) -> None:
        campaign = session.get(Campaign, campaign_id)
        if campaign is not None and campaign.job_id is not None:
            jobs.mark_failed(session, campaign.job_id, error)

    _transaction(session_factory, work)


# -- worker bodies ------------------------------------------------------------------------------
class _ChunkReporter:
    """Throttled heartbeat, progress and cancel checks of one running chunk."""

    def __init__(
        self,
        session_factory: SessionFactory,
        job_id: int,
        task_id: int,
        total: int,
        interval_s: float,
    ) -> None:
        self.session_factory = session_factory
        self.job_id = job_id
        self.task_id = task_id
        self.total = max(total, 1)
        self.done = 0
        self.interval_s = interval_s
        self._last_beat = time.monotonic()
        self._last_check = time.monotonic()
        # Checking on every situation would cost a query per few milliseconds for short
        # profiles; half a second keeps "cancelled within one chunk" without the load.
        self._check_every_s = min(0.5, interval_s)

    def progress(self, n: int) -> None:
        self.done += n
        if time.monotonic() - self._last_beat >= self.interval_s:
            self.beat()

    def beat(self) -> None:
        self._last_beat = time.monotonic()
        fraction = min(1.0, self.done / self.total)

        def work(session: Session) -> None:
            # Writes first: a SQLite transaction that starts by writing waits for the lock.
            session.execute(
                update(CampaignTask)
                .where(CampaignTask.id == self.task_id)
                .values(progress=fraction, heartbeat_at=utcnow())
                .execution_options(synchronize_session=False)
            )
            jobs.heartbeat(session, self.job_id)

        _transaction(self.session_factory, work)

    def should_cancel(self) -> bool:
        if time.monotonic() - self._last_check < self._check_every_s:
            return False
        self._last_check = time.monotonic()
        with self.session_factory() as session:
            row = session.execute(
                select(Job.cancel_requested, Job.status).where(Job.id == self.job_id)
            ).one_or_none()
        return row is None or bool(row[0]) or row[1] in jobs.TERMINAL


@dataclass(frozen=True)
class _Start:
    job_id: int
    task_id: int
    first: int
    last: int
    inputs: _Inputs


def _start_attempt(
    session: Session,
    settings: Settings,
    campaign_id: int,
    kind: CampaignTaskKind,
    index: int,
    *,
    delivery_id: str | None,
    stale_after_s: float,
) -> _Start | None:
    """Count an attempt of one task and mark the job running; None when there is nothing to do.

    Nothing to do: the campaign is gone or finished, the chunk is stored (a redelivery), another
    message of this task is running it right now (a duplicate: the reaper re-sent a message
    that was only slow), or the job was cancelled (then it is marked cancelled) or is over its
    attempt limit (then failed). ``delivery_id`` is the Celery task id of this message (None
    for a direct call, which counts as a message of its own).
    """
    campaign = session.get(Campaign, campaign_id)
    if campaign is None or campaign.job_id is None:
        log.warning("campaign %s does not exist; task dropped", campaign_id)
        return None
    job = session.get(Job, campaign.job_id)
    if job is None or job.status in jobs.TERMINAL:
        return None
    if kind is CampaignTaskKind.CHUNK and index in _done_chunks(session, campaign_id):
        return None
    task = _task(session, campaign_id, kind, index)
    if job.cancel_requested:
        jobs.mark_cancelled(session, job.id)
        return None
    now = utcnow()
    running_elsewhere = (
        task.started_at is not None
        and (delivery_id is None or task.attempt_delivery_id != delivery_id)
        and not jobs.is_stale(task.heartbeat_at, now, stale_after_s)
    )
    if running_elsewhere:
        # The live attempt stores the result; running a second copy would double the work
        # and, counted, could exhaust the attempt limit of a healthy task. The same message
        # delivered again, by contrast, means its previous attempt died (late acknowledgement).
        log.info(
            "campaign %s %s %s: attempt of message %s is alive; duplicate %s dropped",
            campaign_id,
            kind.value,
            index,
            task.attempt_delivery_id,
            delivery_id,
        )
        return None
    if task.attempts >= job.max_attempts:
        jobs.mark_failed(session, job.id, _exhausted(task))
        return None
    task.attempts += 1
    task.attempt_delivery_id = delivery_id
    task.started_at = now
    task.heartbeat_at = now
    task.progress = 0.0
    jobs.mark_running(session, job.id, attempts=max(job.attempts, task.attempts))
    session.flush()
    return _Start(
        job.id,
        task.id,
        task.first_customer,
        task.last_customer,
        _inputs(session, settings, campaign),
    )


def run_chunk(
    session_factory: SessionFactory,
    settings: Settings,
    campaign_id: int,
    chunk_index: int,
    *,
    stale_after_s: float = DEFAULT_STALE_AFTER_S,
    delivery_id: str | None = None,
) -> None:
    """Simulate one chunk of a campaign and store it once (the body of the chunk task).

    Parameters
    ----------
    session_factory : sessionmaker
        Sessions of the application database.
    settings : Settings
        Data directory and broker.
    campaign_id, chunk_index : int
        The chunk to run.
    stale_after_s : float
        The reaper's threshold; heartbeats are written several times within it.
    delivery_id : str, optional
        The Celery task id of the message being run (None: a call of its own).

    Notes
    -----
    Safe to call any number of times for the same chunk: a stored chunk is skipped, and a
    message arriving while another message's attempt of the chunk is alive is dropped without
    counting an attempt. Should two attempts still overlap (the first judged dead too early),
    they write identical files and only one row (the unique key), the loser's
    ``IntegrityError`` meaning "already done". A cancelled job raises nothing: the
    job is marked cancelled and the chunk is not stored.
    """
    start = _transaction(
        session_factory,
        lambda s: _start_attempt(
            s,
            settings,
            campaign_id,
            CampaignTaskKind.CHUNK,
            chunk_index,
            delivery_id=delivery_id,
            stale_after_s=stale_after_s,
        ),
    )
    if start is None:
        _maybe_enqueue_aggregate(session_factory, settings, campaign_id)
        return
    crash = os.environ.get(CRASH_CHUNK_ENV)
    if crash is not None and crash.strip() == str(chunk_index):
        log.error(
            "%s=%s: killing this worker process (test fault injection)", CRASH_CHUNK_ENV, crash
        )
        os._exit(1)
    inputs = start.inputs
    size = start.last - start.first + 1
    reporter = _ChunkReporter(
        session_factory,
        start.job_id,
        start.task_id,
        size * N_SITUATIONS,
        min(5.0, stale_after_s / 5),
    )
    try:
        block = simulate_customers(
            inputs.dataset,
            inputs.vehicle,
            inputs.settings,
            inputs.seed,
            range(start.first, start.last + 1),
            progress=reporter.progress,
            should_cancel=reporter.should_cancel,
        )
    except CampaignCancelled:
        _transaction(session_factory, lambda s: jobs.mark_cancelled(s, start.job_id))
        return
    except ValueError as exc:
        # Deterministic (e.g. a truncation that never accepts): another attempt cannot help.
        message = f"chunk {chunk_index}: {exc}"
        _transaction(session_factory, lambda s: jobs.mark_failed(s, start.job_id, message))
        return
    relpath = chunk_relpath(campaign_id, chunk_index)
    write_chunk(settings.data_dir, relpath, block)
    _store_chunk(session_factory, campaign_id, chunk_index, start, relpath)
    _maybe_enqueue_aggregate(session_factory, settings, campaign_id)


def _store_chunk(
    session_factory: SessionFactory, campaign_id: int, chunk_index: int, start: _Start, relpath: str
) -> None:
    def work(session: Session) -> None:
        session.execute(
            update(CampaignTask)
            .where(CampaignTask.id == start.task_id)
            .values(progress=1.0, heartbeat_at=utcnow())
            .execution_options(synchronize_session=False)
        )
        # Locked, so a cancel cannot commit between this check and the insert: after a
        # campaign turns cancelled, no further chunk is stored (its file stays, unreferenced).
        job = session.scalar(select(Job).where(Job.id == start.job_id).with_for_update())
        if job is None or job.status in jobs.TERMINAL or job.cancel_requested:
            if job is not None and job.cancel_requested:
                jobs.mark_cancelled(session, job.id)
            return
        session.add(
            CampaignChunk(
                campaign_id=campaign_id,
                chunk_index=chunk_index,
                first_customer=start.first,
                last_customer=start.last,
                result_path=relpath,
            )
        )
        session.flush()
        _update_job_progress(session, campaign_id, start.job_id)

    try:
        _transaction(session_factory, work)
    except IntegrityError:
        # Another delivery of this chunk stored it first; its numbers are the same.
        log.info("campaign %s chunk %s was already stored", campaign_id, chunk_index)


def _update_job_progress(session: Session, campaign_id: int, job_id: int) -> None:
    campaign = session.get(Campaign, campaign_id)
    if campaign is not None:
        fraction, _ = _simulated_fraction(session, campaign)
        jobs.heartbeat(session, job_id, progress=fraction)


def _maybe_enqueue_aggregate(
    session_factory: SessionFactory, settings: Settings, campaign_id: int
) -> None:
    """Send the aggregation once, when the distinct chunk rows complete the plan."""

    def claim(session: Session) -> bool:
        campaign = session.get(Campaign, campaign_id)
        if campaign is None:
            return False
        job = session.get(Job, campaign.job_id) if campaign.job_id is not None else None
        if job is None or job.status in jobs.TERMINAL:
            return False
        if len(_done_chunks(session, campaign_id)) < campaign.chunk_count:
            return False
        # Conditional update: of the chunks (or reapers) that see the set complete, exactly
        # one flips sent_at from NULL and sends.
        result = session.execute(
            update(CampaignTask)
            .where(
                CampaignTask.campaign_id == campaign_id,
                CampaignTask.kind == CampaignTaskKind.AGGREGATE.value,
                CampaignTask.sent_at.is_(None),
            )
            .values(sent_at=utcnow())
            .execution_options(synchronize_session=False)
        )
        return bool(getattr(result, "rowcount", 0))

    if _transaction(session_factory, claim):
        crash_point("campaign.before_aggregate_send")
        _send(session_factory, settings, campaign_id, CampaignTaskKind.AGGREGATE, 0)


def _send(
    session_factory: SessionFactory,
    settings: Settings,
    campaign_id: int,
    kind: CampaignTaskKind,
    index: int,
) -> None:
    # sent_at was set (and committed) by the caller's claim; a crash before this send leaves
    # a sent_at without a message, which the reaper treats as stale and sends again.
    if kind is CampaignTaskKind.CHUNK:
        task_id = send_task(settings, TASK_CHUNK, campaign_id, index)
    else:
        task_id = send_task(settings, TASK_AGGREGATE, campaign_id)

    def record(session: Session) -> None:
        session.execute(
            update(CampaignTask)
            .where(
                CampaignTask.campaign_id == campaign_id,
                CampaignTask.kind == kind.value,
                CampaignTask.chunk_index == index,
            )
            .values(celery_task_id=task_id)
            .execution_options(synchronize_session=False)
        )

    _transaction(session_factory, record)


def _build_and_save(
    settings: Settings,
    campaign_id: int,
    inputs: _Inputs,
    rows: list[CampaignChunk],
    overrides: dict[str, Any],
) -> tuple[str | None, list[int]]:
    """Merge the chunk files, build the result and save it.

    Returns the result's relative path, or None and the indices of unreadable chunk files.
    """
    blocks: list[SimulationBlock] = []
    unreadable: list[int] = []
    for row in rows:
        try:
            blocks.append(read_chunk(settings.data_dir, row.result_path))
        except (OSError, KeyError, ValueError) as exc:
            log.error("campaign %s chunk %s: %s", campaign_id, row.chunk_index, exc)
            unreadable.append(row.chunk_index)
    if unreadable:
        return None, unreadable
    t0 = time.perf_counter()
    result = build_result(
        inputs.dataset,
        inputs.vehicle,
        inputs.settings,
        inputs.seed,
        SimulationBlock.concatenate(blocks),
        vehicle_overrides=overrides,
        provenance={"campaign_id": campaign_id, "chunks": len(rows), "runner": "celery"},
    )
    result.provenance["timing_s"] = {"population": round(time.perf_counter() - t0, 3)}
    relpath = result_relpath(campaign_id)
    target = settings.data_dir / relpath
    target.parent.mkdir(parents=True, exist_ok=True)
    result.save(target)
    return relpath, []


@contextmanager
def _heartbeats(
    session_factory: SessionFactory, job_id: int, task_id: int, interval_s: float
) -> Iterator[None]:
    """Beat from a thread while a step without progress callbacks runs (the aggregation)."""
    stop = threading.Event()
    reporter = _ChunkReporter(session_factory, job_id, task_id, 1, interval_s)

    def loop() -> None:
        while not stop.wait(interval_s):
            try:
                reporter.beat()
            except Exception:  # a missed beat is harmless; a dead thread would not be
                log.exception("heartbeat of job %s failed", job_id)

    thread = threading.Thread(target=loop, name=f"heartbeat-{job_id}", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


def aggregate(
    session_factory: SessionFactory,
    settings: Settings,
    campaign_id: int,
    *,
    stale_after_s: float = DEFAULT_STALE_AFTER_S,
    delivery_id: str | None = None,
) -> None:
    """Merge a campaign's chunks into its result.json and mark the job succeeded.

    Idempotent: a finished job makes it a no-op, and the result file is replaced atomically
    with identical content if two deliveries race. A chunk row whose file cannot be read is
    deleted (and its task marked unsent) so the reaper runs that chunk again. Heartbeats are
    written every ``stale_after_s / 5`` (at most 5 s) while the population is built, so a large
    aggregation is not taken for dead.
    """
    start = _transaction(
        session_factory,
        lambda s: _start_attempt(
            s,
            settings,
            campaign_id,
            CampaignTaskKind.AGGREGATE,
            0,
            delivery_id=delivery_id,
            stale_after_s=stale_after_s,
        ),
    )
    if start is None:
        return
    with session_factory() as session:
        campaign = _get_campaign(session, campaign_id)
        rows = list(
            session.scalars(
                select(CampaignChunk)
                .where(CampaignChunk.campaign_id == campaign_id)
                .order_by(CampaignChunk.chunk_index)
            )
        )
        overrides = dict(campaign.vehicle_overrides)
        chunk_count = campaign.chunk_count
    if len({r.chunk_index for r in rows}) < chunk_count:
        log.warning("campaign %s: aggregation before all chunks were stored", campaign_id)
        return
    crash_point("campaign.mid_aggregate")
    interval = min(5.0, stale_after_s / 5)
    with _heartbeats(session_factory, start.job_id, start.task_id, interval):
        relpath, unreadable = _build_and_save(settings, campaign_id, start.inputs, rows, overrides)
    if relpath is None:
        _forget_chunks(session_factory, campaign_id, unreadable)
        return

    def finish(session: Session) -> None:
        if jobs.mark_succeeded(session, start.job_id):
            session.execute(
                update(Campaign)
                .where(Campaign.id == campaign_id)
                .values(result_path=relpath)
                .execution_options(synchronize_session=False)
            )

    _transaction(session_factory, finish)


def _forget_chunks(session_factory: SessionFactory, campaign_id: int, indices: list[int]) -> None:
    def work(session: Session) -> None:
        for row in session.scalars(
            select(CampaignChunk).where(
                CampaignChunk.campaign_id == campaign_id, CampaignChunk.chunk_index.in_(indices)
            )
        ):
            session.delete(row)
        session.execute(
            update(CampaignTask)
            .where(
                CampaignTask.campaign_id == campaign_id,
                (CampaignTask.kind == CampaignTaskKind.AGGREGATE.value)
                | CampaignTask.chunk_index.in_(indices),
            )
            # No attempt of these is running any more: a new message must not be taken for a
            # duplicate of the one that just ended.
            .values(sent_at=None, progress=0.0, started_at=None, attempt_delivery_id=None)
            .execution_options(synchronize_session=False)
        )

    _transaction(session_factory, work)


# -- the reaper ---------------------------------------------------------------------------------
def _last_sign(task: CampaignTask) -> Any:
    signs = [t for t in (task.sent_at, task.heartbeat_at) if t is not None]
    return max(signs) if signs else None


NEVER_SENT_GRACE_S = 30.0
"""A task created but not yet sent is left to its creator's send loop this long (at most
``stale_after_s``) before the reaper sends it, so the two rarely both send it."""


def _exhausted(task: CampaignTask) -> str:
    what = (
        f"chunk {task.chunk_index} (simulated customers {task.first_customer}–{task.last_customer})"
        if task.kind == CampaignTaskKind.CHUNK.value
        else "the aggregation"
    )
    return (
        f"{what} did not finish in {task.attempts} attempts: its worker process died or "
        "exceeded the time limit each time"
    )


def _reap_campaign(
    session: Session, campaign: Campaign, job: Job, stale_after_s: float, queue_moving: bool
) -> tuple[list[tuple[CampaignTaskKind, int]], str | None]:
    """Decide what to do with one active campaign.

    Returns the tasks to send (already claimed: ``sent_at`` set) and the terminal status the
    job was moved to ("failed", "cancelled") or None. ``queue_moving``: some task of an active
    job has beaten within ``stale_after_s``, i.e. the workers are busy, so a message sent but not
    started is waiting its turn rather than lost.
    """
    now = utcnow()
    tasks = list(
        session.scalars(select(CampaignTask).where(CampaignTask.campaign_id == campaign.id))
    )
    done = _done_chunks(session, campaign.id)
    missing = [
        t for t in tasks if t.kind == CampaignTaskKind.CHUNK.value and t.chunk_index not in done
    ]
    if job.cancel_requested:
        if all(jobs.is_stale(_last_sign(t), now, stale_after_s) for t in missing):
            jobs.mark_cancelled(session, job.id)
            return [], JobStatus.CANCELLED.value
        return [], None
    # Chunks first; the aggregation only once every chunk is stored.
    pending = missing or [t for t in tasks if t.kind == CampaignTaskKind.AGGREGATE.value]
    grace = min(stale_after_s, NEVER_SENT_GRACE_S)
    to_send: list[tuple[CampaignTaskKind, int]] = []
    for task in pending:
        if task.sent_at is None:
            if (now - job.created_at).total_seconds() < grace:
                continue  # its creator is probably sending it right now
        elif task.started_at is not None and task.started_at >= task.sent_at:
            # Started since it was last sent: alive as long as it beats.
            if not jobs.is_stale(task.heartbeat_at, now, stale_after_s):
                continue
        elif queue_moving or not jobs.is_stale(task.sent_at, now, stale_after_s):
            # Sent and not started: waiting behind other tasks while the workers are busy
            # (however long that takes); lost only if they idle past the threshold.
            continue
        if task.attempts >= job.max_attempts:
            jobs.mark_failed(session, job.id, _exhausted(task))
            return [], JobStatus.FAILED.value
        # Claimed by a conditional update: of several reapers (one per worker) that judged
        # the task dead from the same sent_at, one sends it.
        claimed = session.execute(
            update(CampaignTask)
            .where(
                CampaignTask.id == task.id,
                CampaignTask.sent_at.is_(None)
                if task.sent_at is None
                else CampaignTask.sent_at == task.sent_at,
            )
            .values(sent_at=now)
            .execution_options(synchronize_session=False)
        )
        if getattr(claimed, "rowcount", 0):
            to_send.append((CampaignTaskKind(task.kind), task.chunk_index))
    if job.sent_at is None and to_send:
        job.sent_at = now
    return to_send, None


def reap(
    session_factory: SessionFactory, settings: Settings, *, stale_after_s: float
) -> dict[str, int]:
    """Reconcile the active campaigns with reality (ARCHITECTURE.md, Jobs).

    For every queued or running campaign job: tasks never sent are sent; tasks whose last sign
    of life (send or heartbeat) is older than ``stale_after_s`` and that have no stored result
    are sent again — the chunks first, and the aggregation once every chunk is stored; a task
    whose attempts reached the job's limit fails the campaign with a readable error; a
    campaign with a cancel request and no live chunk is marked cancelled.

    Parameters
    ----------
    session_factory : sessionmaker
        Sessions of the application database.
    settings : Settings
        Broker to send to.
    stale_after_s : float
        Age of a last sign of life beyond which an attempt counts as dead (0: everything
        unstored is re-sent, as tests do).

    Returns
    -------
    dict
        Counts: ``campaigns`` examined, ``chunks_sent``, ``aggregations_sent``, ``failed``,
        ``cancelled``.
    """
    report = {"campaigns": 0, "chunks_sent": 0, "aggregations_sent": 0, "failed": 0, "cancelled": 0}
    with session_factory() as session:
        last_beat = session.scalar(
            select(func.max(CampaignTask.heartbeat_at))
            .join(Campaign, Campaign.id == CampaignTask.campaign_id)
            .join(Job, Job.id == Campaign.job_id)
            .where(Job.status.in_(jobs.ACTIVE))
        )
        ids = list(
            session.scalars(
                select(Campaign.id)
                .join(Job, Job.id == Campaign.job_id)
                .where(Job.kind == JobKind.CAMPAIGN.value, Job.status.in_(jobs.ACTIVE))
                .order_by(Campaign.id)
            )
        )
    queue_moving = not jobs.is_stale(last_beat, utcnow(), stale_after_s)
    for campaign_id in ids:

        def work(
            session: Session, campaign_id: int = campaign_id
        ) -> tuple[list[tuple[CampaignTaskKind, int]], str | None]:
            campaign = session.get(Campaign, campaign_id)
            job = session.get(Job, campaign.job_id) if campaign and campaign.job_id else None
            if campaign is None or job is None or job.status in jobs.TERMINAL:
                return [], None
            return _reap_campaign(session, campaign, job, stale_after_s, queue_moving)

        try:
            to_send, outcome = _transaction(session_factory, work)
        except Exception:  # one broken campaign must not stop the reaper for the others
            log.exception("reaper: campaign %s", campaign_id)
            continue
        report["campaigns"] += 1
        if outcome is not None:
            report[outcome] += 1
        for kind, index in to_send:
            try:
                _send(session_factory, settings, campaign_id, kind, index)
            except BROKER_ERRORS as exc:
                # Claimed but not sent: stale after stale_after_s, so the next run sends it.
                log.warning("reaper: broker unavailable (%s)", exc)
                return report
            key = "chunks_sent" if kind is CampaignTaskKind.CHUNK else "aggregations_sent"
            report[key] += 1
    if any(report[k] for k in ("chunks_sent", "aggregations_sent", "failed", "cancelled")):
        log.info("reaper: %s", report)
    return report
