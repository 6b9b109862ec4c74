"""The worker bodies of a study: one chunk of one variant's customers, and the aggregation.

Both follow the job protocol of `roadload_service.jobs`: the attempt is counted in a committed
step of its own (`start_attempt`), the inputs are read afterwards (a failing read is recorded
and fails the study at the limit, `attempt_failed`), one `Reporter` beats, reports progress
and checks the cancel flag, and files are written durably before the rows naming them commit
(`roadload_service.jobs.flow.finish`, which also sends the aggregation once every chunk unit
is finished).

1. `run_chunk` simulates one chunk of one simulating variant — a campaign's chunk
   (`roadload.simulate_customers`) with the variant's settings and vehicle and the study's
   seed — and writes it in the campaigns' chunk format.
2. `aggregate` concatenates each simulating variant's chunks, builds every variant's result
   with `roadload.variant_result` (population-only variants from the baseline's simulations),
   writes each variant's result.json, then `roadload.study_document` as study.json.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from roadload import (
    N_SITUATIONS,
    CampaignCancelled,
    CampaignResult,
    RegionDataset,
    SimulationBlock,
    StudyPlan,
    simulate_customers,
    study_document,
    variant_result,
)
from roadload import Vehicle as CoreVehicle
from roadload_service.campaigns import result_files
from roadload_service.campaigns.models import Campaign
from roadload_service.campaigns.storage import read_chunk, write_chunk
from roadload_service.datasets.models import DatasetVersion
from roadload_service.datasets.service import load_version
from roadload_service.db import run_transaction
from roadload_service.faults import crash_point
from roadload_service.jobs import service as jobs
from roadload_service.jobs.files import write_durably
from roadload_service.jobs.flow import finish, send_aggregate
from roadload_service.jobs.kinds import units_of
from roadload_service.jobs.models import JobUnit
from roadload_service.jobs.reporter import Reporter, beat_interval
from roadload_service.jobs.units import (
    DEFAULT_STALE_AFTER_S,
    Attempt,
    attempt_failed,
    start_attempt,
)
from roadload_service.metrics import unit_duration
from roadload_service.settings import Settings
from roadload_service.studies.models import Study
from roadload_service.studies.scheduled import (
    AGGREGATE,
    CHUNK,
    KIND,
    ChunkUnit,
    chunk_units,
    unit_what,
)
from roadload_service.studies.service import StudyStateError, progress_of
from roadload_service.studies.storage import chunk_relpath, study_relpath, variant_result_relpath

log = logging.getLogger(__name__)

SessionFactory = sessionmaker[Session]


@dataclass(frozen=True)
class _Unit:
    job_id: int
    unit_id: int
    planned: ChunkUnit | None
    """What a chunk unit simulates (None for the aggregation, or a unit the plan lacks)."""


@dataclass(frozen=True)
class _Inputs:
    dataset: RegionDataset
    plan: StudyPlan
    chunk_size: int
    plan_doc: dict[str, Any]
    reference_campaign_id: int | None


def _unit(sessions: SessionFactory, study_id: int, name: str, index: int) -> _Unit | None:
    with sessions() as session:
        found = session.execute(
            select(JobUnit.job_id, JobUnit.id, Study.plan, Study.chunk_size)
            .join(Study, Study.job_id == JobUnit.job_id)
            .where(Study.id == study_id, JobUnit.name == name, JobUnit.index == index)
        ).one_or_none()
    if found is None:
        log.warning("study %s has no %s unit %s; task dropped", study_id, name, index)
        return None
    job_id, unit_id, plan, chunk_size = found
    planned = None
    if name == CHUNK:
        planned = {u.unit_index: u for u in chunk_units(plan, int(chunk_size))}.get(index)
    return _Unit(int(job_id), int(unit_id), planned)


def _what(name: str, planned: ChunkUnit | None) -> str:
    if name == AGGREGATE or planned is None:
        return "the study's aggregation"
    return unit_what(planned)


def _read_inputs(sessions: SessionFactory, settings: Settings, study_id: int) -> _Inputs:
    """Read a study's inputs (its dataset version's files; the plan rebuilt), after the start."""
    with sessions() as session:
        study = session.get(Study, study_id)
        if study is None:
            raise StudyStateError(f"study {study_id} is gone")
        version = session.get(DatasetVersion, study.dataset_version_id)
        if version is None:
            raise StudyStateError(f"study {study_id}: its dataset version is gone")
        dataset = load_version(version, settings.data_dir)
        base = CoreVehicle.from_dict(study.vehicle_snapshot)
        return _Inputs(
            dataset=dataset,
            plan=StudyPlan.from_dict(study.plan, dataset, base),
            chunk_size=int(study.chunk_size),
            plan_doc=dict(study.plan),
            reference_campaign_id=study.reference_campaign_id,
        )


def _inputs_or_fail(
    sessions: SessionFactory, settings: Settings, study_id: int, attempt: Attempt, what: str
) -> _Inputs | None:
    try:
        return _read_inputs(sessions, settings, study_id)
    except Exception as exc:  # any failure to read: recorded, and the attempt limit applies
        attempt_failed(sessions, JobUnit, attempt, f"{what}: its inputs cannot be read ({exc})")
        return None


def _fail(sessions: SessionFactory, job_id: int, error: str) -> None:
    run_transaction(sessions, lambda s: jobs.mark_failed(s, job_id, error))


def run_chunk(
    session_factory: SessionFactory,
    settings: Settings,
    study_id: int,
    unit_index: int,
    *,
    stale_after_s: float = DEFAULT_STALE_AFTER_S,
    delivery_id: str | None = None,
) -> None:
    """Simulate one chunk unit of a study and store it once (the body of the chunk task).

    Parameters
    ----------
    session_factory : sessionmaker
        Sessions of the application database.
    settings : Settings
        Data directory and broker.
    study_id : int
        The study.
    unit_index : int
        The chunk unit's index (`roadload_service.studies.scheduled.chunk_units`).
    stale_after_s : float
        The reaper's threshold; heartbeats are written several times within it.
    delivery_id : str, optional
        The Celery task id of the message being run (None: a call of its own).

    Notes
    -----
    Safe to call any number of times: a finished unit is skipped (and the aggregation sent
    if it is due), a duplicate of a live attempt is dropped, and two overlapping attempts
    write identical files (the draws depend on the seed and the customers only) and finish
    the unit once. A cancelled study raises nothing: it is marked cancelled.
    """
    unit = _unit(session_factory, study_id, CHUNK, unit_index)
    if unit is None:
        return

    def is_done(session: Session) -> bool:
        row = session.get(JobUnit, unit.unit_id)
        return row is None or row.finished_at is not None

    attempt = start_attempt(
        session_factory,
        JobUnit,
        unit.job_id,
        unit.unit_id,
        delivery_id=delivery_id,
        stale_after_s=stale_after_s,
        what=_what(CHUNK, unit.planned),
        kind=KIND.name,
        unit_name=CHUNK,
        is_done=is_done,
    )
    if attempt is None:
        # A redelivery of a stored chunk: the aggregation may still be unsent (a crash after
        # the chunk that completed the set was stored); sending it is claimed, so once.
        send_aggregate(session_factory, settings, KIND, unit.job_id)
        return
    began = time.monotonic()
    crash_point("study.mid_chunk", str(unit_index))
    inputs = _inputs_or_fail(
        session_factory, settings, study_id, attempt, f"chunk unit {unit_index}"
    )
    if inputs is None:
        unit_duration(KIND.name, CHUNK, time.monotonic() - began, "failed")
        return
    planned = unit.planned
    if planned is None:
        _fail(session_factory, attempt.job_id, f"the study's plan has no chunk unit {unit_index}")
        return
    what = _what(CHUNK, planned)
    variant = inputs.plan.variants[planned.variant]
    reporter = Reporter(
        session_factory,
        JobUnit,
        attempt,
        beat_interval(stale_after_s),
        total=planned.customers * N_SITUATIONS,
    )
    try:
        block = simulate_customers(
            inputs.dataset,
            variant.vehicle,
            variant.settings,
            inputs.plan.seed,
            range(planned.first, planned.last + 1),
            progress=reporter.add,
            should_cancel=reporter.should_cancel,
        )
    except CampaignCancelled:
        run_transaction(session_factory, lambda s: jobs.mark_cancelled(s, attempt.job_id))
        unit_duration(KIND.name, CHUNK, time.monotonic() - began, "cancelled")
        return
    except ValueError as exc:
        # Deterministic (e.g. a truncation that never accepts): another attempt cannot help.
        _fail(session_factory, attempt.job_id, f"{what}: {exc}")
        unit_duration(KIND.name, CHUNK, time.monotonic() - began, "failed")
        return
    write_chunk(settings.data_dir, chunk_relpath(study_id, planned.variant, planned.chunk), block)

    def store(session: Session) -> None:
        study = session.get(Study, study_id)
        if study is not None:
            fraction, _, _ = progress_of(study, units_of(session, attempt.job_id))
            jobs.heartbeat(session, attempt.job_id, progress=fraction)

    finish(session_factory, settings, KIND, attempt, store)
    unit_duration(KIND.name, CHUNK, time.monotonic() - began)


def _blocks(
    settings: Settings, study_id: int, inputs: _Inputs
) -> tuple[dict[int, SimulationBlock], list[int]]:
    """Return each simulating variant's concatenated chunks, and the unreadable units."""
    by_variant: dict[int, list[SimulationBlock]] = {}
    unreadable: list[int] = []
    for planned in chunk_units(inputs.plan_doc, inputs.chunk_size):
        relpath = chunk_relpath(study_id, planned.variant, planned.chunk)
        try:
            block = read_chunk(settings.data_dir, relpath)
        except (OSError, KeyError, ValueError) as exc:
            log.error("study %s chunk unit %s: %s", study_id, planned.unit_index, exc)
            unreadable.append(planned.unit_index)
            continue
        by_variant.setdefault(planned.variant, []).append(block)
    blocks = {v: SimulationBlock.concatenate(parts) for v, parts in by_variant.items()}
    return blocks, unreadable


def _forget_units(sessions: SessionFactory, job_id: int, indices: list[int]) -> None:
    """Mark chunk units whose files are unreadable (and the aggregation) as never run.

    The reaper then sends them again; no attempt of them is running, so a new message must
    not be taken for a duplicate of the one that ended.
    """

    def work(session: Session) -> None:
        session.execute(
            update(JobUnit)
            .where(
                JobUnit.job_id == job_id,
                ((JobUnit.name == CHUNK) & JobUnit.index.in_(indices))
                | (JobUnit.name == AGGREGATE),
            )
            .values(
                finished_at=None,
                sent_at=None,
                progress=0.0,
                started_at=None,
                attempt_delivery_id=None,
            )
            .execution_options(synchronize_session=False)
        )

    run_transaction(sessions, work)


def _reference(
    sessions: SessionFactory, settings: Settings, campaign_id: int | None
) -> tuple[CampaignResult | None, str | None]:
    """Return the reference campaign's result and its name (None, None without one).

    Raises
    ------
    StudyStateError
        The reference campaign (or its result file) is gone.
    """
    if campaign_id is None:
        return None, None
    with sessions() as session:
        campaign = session.get(Campaign, campaign_id)
        if campaign is None:
            raise StudyStateError(f"its reference campaign {campaign_id} is gone")
        name = campaign.name or f"campaign {campaign_id}"
        return result_files.campaign_result(settings, campaign), name


def aggregate(
    session_factory: SessionFactory,
    settings: Settings,
    study_id: int,
    *,
    stale_after_s: float = DEFAULT_STALE_AFTER_S,
    delivery_id: str | None = None,
) -> None:
    """Build every variant's result and the study's study.json; mark the study succeeded.

    Idempotent: a finished job makes it a no-op, and the files are replaced atomically with
    identical content if two deliveries race. A chunk file that cannot be read makes its unit
    (and the aggregation) unsent again, for the reaper to run. Heartbeats are written from a
    thread while the populations are built.
    """
    unit = _unit(session_factory, study_id, AGGREGATE, 0)
    if unit is None:
        return
    attempt = start_attempt(
        session_factory,
        JobUnit,
        unit.job_id,
        unit.unit_id,
        delivery_id=delivery_id,
        stale_after_s=stale_after_s,
        what=_what(AGGREGATE, None),
        kind=KIND.name,
        unit_name=AGGREGATE,
    )
    if attempt is None:
        return
    began = time.monotonic()
    inputs = _inputs_or_fail(session_factory, settings, study_id, attempt, "the aggregation")
    if inputs is None:
        unit_duration(KIND.name, AGGREGATE, time.monotonic() - began, "failed")
        return
    with session_factory() as session:
        unfinished = [
            u.index
            for u in units_of(session, attempt.job_id)
            if u.name == CHUNK and u.finished_at is None
        ]
    if unfinished:
        log.warning("study %s: aggregation before all chunks were stored", study_id)
        return
    crash_point("study.mid_aggregate")
    try:
        reference, reference_name = _reference(
            session_factory, settings, inputs.reference_campaign_id
        )
    except Exception as exc:  # a deleted or damaged reference: no attempt can bring it back
        _fail(session_factory, attempt.job_id, f"the aggregation: {exc}")
        unit_duration(KIND.name, AGGREGATE, time.monotonic() - began, "failed")
        return
    reporter = Reporter(session_factory, JobUnit, attempt, beat_interval(stale_after_s))
    plan = inputs.plan
    try:
        with reporter.beating():
            blocks, unreadable = _blocks(settings, study_id, inputs)
            if unreadable:
                _forget_units(session_factory, attempt.job_id, unreadable)
                unit_duration(KIND.name, AGGREGATE, time.monotonic() - began, "failed")
                return
            results: dict[int, CampaignResult] = {}
            count = len(plan.variants)
            for k, variant in enumerate(plan.variants):

                def step(_stage: str, done: int, total: int, k: int = k) -> None:
                    reporter.report((k + done / max(total, 1)) / count)

                block = blocks[variant.index if variant.simulates else plan.baseline.index]
                result = variant_result(
                    plan, variant, inputs.dataset, block, population_progress=step
                )
                result.provenance.update({"study_id": study_id, "runner": "celery"})
                # The core writes result.json (and its sidecar above the inline limit) each
                # under a unique temporary name, fsynced and renamed.
                target = settings.data_dir / variant_result_relpath(study_id, variant.index)
                target.parent.mkdir(parents=True, exist_ok=True)
                result.save(target)
                results[variant.index] = result
            doc = study_document(
                plan,
                results,
                reference=reference,
                reference_name=reference_name,
                provenance={"study_id": study_id, "runner": "celery"},
            )
    except ValueError as exc:
        # A StudyError of the document (deterministic): another attempt gives the same.
        _fail(session_factory, attempt.job_id, f"the aggregation: {exc}")
        unit_duration(KIND.name, AGGREGATE, time.monotonic() - began, "failed")
        return
    except BaseException:
        unit_duration(KIND.name, AGGREGATE, time.monotonic() - began, "failed")
        raise
    content = json.dumps(doc, indent=1).encode("utf-8")
    relpath = study_relpath(study_id)
    write_durably(settings.data_dir / relpath, lambda fh: fh.write(content))

    def store(session: Session) -> None:
        session.execute(
            update(Study)
            .where(Study.id == study_id)
            .values(result_path=relpath)
            .execution_options(synchronize_session=False)
        )

    finish(session_factory, settings, KIND, attempt, store)
    unit_duration(KIND.name, AGGREGATE, time.monotonic() - began)


def fail_study(session_factory: SessionFactory, study_id: int, error: str) -> None:
    """Fail a study's job with a readable ``error`` (no-op if it has finished)."""
    run_transaction(session_factory, lambda s: jobs.mark_failed_of(s, Study, study_id, error))
