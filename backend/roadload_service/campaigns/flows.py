"""The worker bodies of a campaign: one chunk of customers, and the aggregation.

Both follow the job protocol of `roadload_service.jobs`: the attempt is counted in a committed
step of its own (`start_attempt`: duplicates of a live attempt dropped, the attempt limit
applied), the inputs are read afterwards (a failing read is recorded and fails the campaign
at the limit, `attempt_failed`), one `Reporter` beats, reports progress and checks the cancel
flag, and the files are written durably before the rows naming them are committed.

1. `run_chunk` simulates one chunk's customers, writes the arrays to a file and inserts the
   chunk's `CampaignChunk` row once (unique key). Completion is decided from the distinct
   chunk rows present; the chunk that completes the set sends the aggregation, claimed by a
   conditional update so it is sent once.
2. `aggregate` merges the chunk files, builds the result with `roadload.build_result`, writes
   ``result.json`` (its range-spectra sidecar when the chunks carry spectra, and its
   per-customer sidecar above 100 000 customers) with `roadload.CampaignResult.save` and marks
   the job succeeded.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from roadload import (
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
from roadload_service.campaigns.service import CampaignStateError, done_chunks
from roadload_service.campaigns.status import simulated_fraction
from roadload_service.campaigns.storage import (
    chunk_relpath,
    read_chunk,
    result_relpath,
    write_chunk,
)
from roadload_service.datasets.models import DatasetVersion
from roadload_service.datasets.service import load_version
from roadload_service.db import run_transaction, utcnow
from roadload_service.faults import crash_point
from roadload_service.jobs import service as jobs
from roadload_service.jobs.models import Job
from roadload_service.jobs.queue import TASK_AGGREGATE
from roadload_service.jobs.reporter import Reporter, beat_interval
from roadload_service.jobs.units import (
    DEFAULT_STALE_AFTER_S,
    Attempt,
    Send,
    attempt_failed,
    claim,
    finish_unit,
    send_and_record,
    start_attempt,
)
from roadload_service.metrics import unit_duration
from roadload_service.settings import Settings

log = logging.getLogger(__name__)

SessionFactory = sessionmaker[Session]

KIND = "campaign"
"""The campaigns' ``jobs.kind`` (and metrics label)."""


@dataclass(frozen=True)
class _Inputs:
    dataset: RegionDataset
    vehicle: CoreVehicle
    settings: CampaignSettings
    seed: int


@dataclass(frozen=True)
class _Unit:
    job_id: int
    task_id: int
    first: int
    last: int


def task_what(kind: str, index: int, first: int, last: int) -> str:
    """Return a campaign task in words (for errors)."""
    if kind == CampaignTaskKind.CHUNK.value:
        return f"chunk {index} (simulated customers {first}–{last})"
    return "the aggregation"


def _unit(
    sessions: SessionFactory, campaign_id: int, kind: CampaignTaskKind, index: int
) -> _Unit | None:
    with sessions() as session:
        campaign = session.get(Campaign, campaign_id)
        if campaign is None or campaign.job_id is None:
            log.warning("campaign %s does not exist; task dropped", campaign_id)
            return None
        task = session.scalar(
            select(CampaignTask).where(
                CampaignTask.campaign_id == campaign_id,
                CampaignTask.kind == kind.value,
                CampaignTask.chunk_index == index,
            )
        )
        if task is None:
            log.warning("campaign %s has no %s task %s; dropped", campaign_id, kind.value, index)
            return None
        return _Unit(campaign.job_id, task.id, task.first_customer, task.last_customer)


def _start(
    sessions: SessionFactory,
    unit: _Unit,
    campaign_id: int,
    kind: CampaignTaskKind,
    index: int,
    *,
    delivery_id: str | None,
    stale_after_s: float,
) -> Attempt | None:
    is_done = None
    if kind is CampaignTaskKind.CHUNK:

        def is_done(session: Session) -> bool:
            return index in done_chunks(session, campaign_id)

    return start_attempt(
        sessions,
        CampaignTask,
        unit.job_id,
        unit.task_id,
        delivery_id=delivery_id,
        stale_after_s=stale_after_s,
        what=task_what(kind.value, index, unit.first, unit.last),
        is_done=is_done,
        kind=KIND,
        unit_name=kind.value,
    )


def _read_inputs(sessions: SessionFactory, settings: Settings, campaign_id: int) -> _Inputs:
    """Read a campaign's inputs (its dataset version's files included), after the start."""
    with sessions() as session:
        campaign = session.get(Campaign, campaign_id)
        if campaign is None:
            raise CampaignStateError(f"campaign {campaign_id} is gone")
        version = session.get(DatasetVersion, campaign.dataset_version_id)
        if version is None:
            raise CampaignStateError(f"campaign {campaign.id}: its dataset version is gone")
        return _Inputs(
            dataset=load_version(version, settings.data_dir),
            vehicle=CoreVehicle.from_dict(campaign.vehicle_snapshot),
            settings=CampaignSettings.from_dict(campaign.settings),
            seed=int(campaign.seed),
        )


def _inputs_or_fail(
    sessions: SessionFactory, settings: Settings, campaign_id: int, attempt: Attempt, what: str
) -> _Inputs | None:
    try:
        return _read_inputs(sessions, settings, campaign_id)
    except Exception as exc:  # any failure to read: recorded, and the limit applies
        attempt_failed(
            sessions, CampaignTask, attempt, f"{what}: its inputs cannot be read ({exc})"
        )
        return None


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
    kind = CampaignTaskKind.CHUNK
    unit = _unit(session_factory, campaign_id, kind, chunk_index)
    if unit is None:
        return
    attempt = _start(
        session_factory,
        unit,
        campaign_id,
        kind,
        chunk_index,
        delivery_id=delivery_id,
        stale_after_s=stale_after_s,
    )
    if attempt is None:
        _maybe_enqueue_aggregate(session_factory, settings, campaign_id)
        return
    began = time.monotonic()
    crash_point("campaign.mid_chunk", str(chunk_index))
    what = f"chunk {chunk_index}"
    inputs = _inputs_or_fail(session_factory, settings, campaign_id, attempt, what)
    if inputs is None:
        unit_duration(KIND, kind.value, time.monotonic() - began, "failed")
        return
    reporter = Reporter(
        session_factory,
        CampaignTask,
        attempt,
        beat_interval(stale_after_s),
        total=(unit.last - unit.first + 1) * N_SITUATIONS,
    )
    try:
        block = simulate_customers(
            inputs.dataset,
            inputs.vehicle,
            inputs.settings,
            inputs.seed,
            range(unit.first, unit.last + 1),
            progress=reporter.add,
            should_cancel=reporter.should_cancel,
        )
    except CampaignCancelled:
        run_transaction(session_factory, lambda s: jobs.mark_cancelled(s, attempt.job_id))
        unit_duration(KIND, kind.value, time.monotonic() - began, "cancelled")
        return
    except ValueError as exc:
        # Deterministic (e.g. a truncation that never accepts): another attempt cannot help.
        message = f"chunk {chunk_index}: {exc}"
        run_transaction(session_factory, lambda s: jobs.mark_failed(s, attempt.job_id, message))
        unit_duration(KIND, kind.value, time.monotonic() - began, "failed")
        return
    relpath = chunk_relpath(campaign_id, chunk_index)
    write_chunk(settings.data_dir, relpath, block)
    _store_chunk(session_factory, campaign_id, chunk_index, unit, attempt, relpath)
    unit_duration(KIND, kind.value, time.monotonic() - began)
    _maybe_enqueue_aggregate(session_factory, settings, campaign_id)


def _store_chunk(
    session_factory: SessionFactory,
    campaign_id: int,
    chunk_index: int,
    unit: _Unit,
    attempt: Attempt,
    relpath: str,
) -> None:
    def work(session: Session) -> None:
        # The job locked first (as every writer of job and unit): a cancel cannot commit
        # between this check and the insert, so after a campaign turns cancelled no further
        # chunk is stored (its file stays, unreferenced).
        job = session.scalar(select(Job).where(Job.id == attempt.job_id).with_for_update())
        if job is None or job.status in jobs.TERMINAL or job.cancel_requested:
            if job is not None and job.cancel_requested:
                jobs.mark_cancelled(session, job.id)
            return
        finish_unit(session, CampaignTask, attempt.unit_id)
        session.add(
            CampaignChunk(
                campaign_id=campaign_id,
                chunk_index=chunk_index,
                first_customer=unit.first,
                last_customer=unit.last,
                result_path=relpath,
            )
        )
        session.flush()
        campaign = session.get(Campaign, campaign_id)
        if campaign is not None:
            fraction, _ = simulated_fraction(session, campaign)
            jobs.heartbeat(session, attempt.job_id, progress=fraction)

    try:
        run_transaction(session_factory, work)
    except IntegrityError:
        # Another delivery of this chunk stored it first; its numbers are the same.
        log.info("campaign %s chunk %s was already stored", campaign_id, chunk_index)


def _maybe_enqueue_aggregate(
    session_factory: SessionFactory, settings: Settings, campaign_id: int
) -> None:
    """Send the aggregation once, when the distinct chunk rows complete the plan."""

    def claim_it(session: Session) -> tuple[int, Send] | None:
        campaign = session.get(Campaign, campaign_id)
        if campaign is None or campaign.job_id is None:
            return None
        job = session.scalar(select(Job).where(Job.id == campaign.job_id).with_for_update())
        if job is None or job.status in jobs.TERMINAL:
            return None
        if len(done_chunks(session, campaign_id)) < campaign.chunk_count:
            return None
        task = session.scalar(
            select(CampaignTask).where(
                CampaignTask.campaign_id == campaign_id,
                CampaignTask.kind == CampaignTaskKind.AGGREGATE.value,
                CampaignTask.sent_at.is_(None),
            )
        )
        if task is None:
            return None
        # Conditional update: of the chunks (or reapers) that see the set complete, exactly
        # one moves sent_at from NULL and sends.
        task_id = claim(session, CampaignTask, task, utcnow())
        if task_id is None:
            return None
        return job.id, Send(task.id, TASK_AGGREGATE, (campaign_id,), task_id)

    claimed = run_transaction(session_factory, claim_it)
    if claimed is not None:
        crash_point("campaign.before_aggregate_send")
        send_and_record(session_factory, settings, CampaignTask, claimed[0], [claimed[1]])


def _build_and_save(
    settings: Settings,
    campaign_id: int,
    inputs: _Inputs,
    rows: list[CampaignChunk],
    overrides: dict[str, Any],
    reporter: Reporter,
) -> tuple[str | None, list[int]]:
    """Merge the chunk files, build the result and save it durably.

    The population stage's steps (usage, damage, bootstrap and convergence per criterion)
    set the aggregation task's progress through ``reporter``; its beats write it.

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
        population_progress=lambda _stage, done, total: reporter.report(done / total),
    )
    result.provenance["timing_s"] = {"population": round(time.perf_counter() - t0, 3)}
    relpath = result_relpath(campaign_id)
    target = settings.data_dir / relpath
    target.parent.mkdir(parents=True, exist_ok=True)
    # The core writes result.json, its range spectra (result.json.spectra.bin, unless a chunk
    # of an earlier release had none) and, above 100 000 customers, its binary sidecar
    # (result.json.customers.bin) that the API pages from, the sidecars first, each under a
    # unique temporary name, fsynced and renamed: no crash leaves a result.json naming a
    # missing or partial sidecar.
    result.save(target)
    return relpath, []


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
    kind = CampaignTaskKind.AGGREGATE
    unit = _unit(session_factory, campaign_id, kind, 0)
    if unit is None:
        return
    attempt = _start(
        session_factory,
        unit,
        campaign_id,
        kind,
        0,
        delivery_id=delivery_id,
        stale_after_s=stale_after_s,
    )
    if attempt is None:
        return
    began = time.monotonic()
    inputs = _inputs_or_fail(session_factory, settings, campaign_id, attempt, "the aggregation")
    if inputs is None:
        unit_duration(KIND, kind.value, time.monotonic() - began, "failed")
        return
    with session_factory() as session:
        campaign = session.get(Campaign, campaign_id)
        rows = list(
            session.scalars(
                select(CampaignChunk)
                .where(CampaignChunk.campaign_id == campaign_id)
                .order_by(CampaignChunk.chunk_index)
            )
        )
        overrides = dict(campaign.vehicle_overrides) if campaign is not None else {}
        chunk_count = campaign.chunk_count if campaign is not None else 0
    if campaign is None or len({r.chunk_index for r in rows}) < chunk_count:
        log.warning("campaign %s: aggregation before all chunks were stored", campaign_id)
        return
    crash_point("campaign.mid_aggregate")
    reporter = Reporter(session_factory, CampaignTask, attempt, beat_interval(stale_after_s))
    try:
        with reporter.beating():
            relpath, unreadable = _build_and_save(
                settings, campaign_id, inputs, rows, overrides, reporter
            )
    except BaseException:
        unit_duration(KIND, kind.value, time.monotonic() - began, "failed")
        raise
    if relpath is None:
        _forget_chunks(session_factory, campaign_id, unreadable)
        unit_duration(KIND, kind.value, time.monotonic() - began, "failed")
        return

    def finish(session: Session) -> None:
        if jobs.mark_succeeded(session, attempt.job_id):
            session.execute(
                update(Campaign)
                .where(Campaign.id == campaign_id)
                .values(result_path=relpath)
                .execution_options(synchronize_session=False)
            )

    run_transaction(session_factory, finish)
    unit_duration(KIND, kind.value, time.monotonic() - began)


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

    run_transaction(session_factory, work)


def fail_campaign(session_factory: SessionFactory, campaign_id: int, error: str) -> None:
    """Fail a campaign's job with a readable ``error`` (no-op if it has finished)."""
    run_transaction(session_factory, lambda s: jobs.mark_failed_of(s, Campaign, campaign_id, error))
