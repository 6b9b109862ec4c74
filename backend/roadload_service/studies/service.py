"""Sensitivity studies: planning, creation, lookups, status and deletion (a job kind).

1. `prepare_study` checks the inputs and plans the study with `roadload.plan_study` (every
   variant's settings validated by `roadload.CampaignSettings`), without writing anything: a
   refused request stores nothing. The views then apply the campaign limits to every variant.
2. `create_study` commits a queued `Job`, the `Study` (its plan included) and its units (one
   `JobUnit` per chunk of each simulating variant, `roadload_service.studies.scheduled`, plus
   the aggregation), *then* sends the chunks and records the sends. A crash in between leaves
   ``sent_at`` NULL, which the reaper repairs.
3. `roadload_service.studies.flows` holds the worker bodies; `.scheduled` the kind.

Every variant runs with the study's seed (common random numbers), and a chunk's draws depend
only on the seed and its customers, so the result equals ``roadload study run`` whatever the
chunking, the redeliveries or the workers.
"""

from __future__ import annotations

import json
import logging
import secrets
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

# Every table, so foreign keys to users, vehicles, campaigns resolve in a worker process.
import roadload_service.models  # noqa: F401
from roadload import N_SITUATIONS, CampaignSettings, StudyPlan, factor_from_dict, plan_study
from roadload import Vehicle as CoreVehicle
from roadload_service.audit.service import record
from roadload_service.campaigns.models import Campaign
from roadload_service.campaigns.service import default_chunk_size, resolve_version
from roadload_service.campaigns.status import population_weight
from roadload_service.datasets.models import DatasetVersion, Region
from roadload_service.datasets.service import load_version
from roadload_service.db import utcnow
from roadload_service.jobs import service as jobs
from roadload_service.jobs.flow import add_units, send_new
from roadload_service.jobs.kinds import units_of
from roadload_service.jobs.models import Job, JobKind, JobStatus, JobUnit
from roadload_service.queries import count_of, where_given
from roadload_service.settings import Settings
from roadload_service.studies.models import Study
from roadload_service.studies.scheduled import AGGREGATE, CHUNK, KIND, ChunkUnit, chunk_units
from roadload_service.studies.storage import (
    study_dir,
    study_relpath,
    variant_result_relpath,
)
from roadload_service.vehicles.service import core_vehicle

log = logging.getLogger(__name__)

# The job protocol's errors, under the names this kind's callers use: invalid settings,
# factors or sizes (422); no study, or no dataset version, region, vehicle or campaign it
# names (404); not in a state that allows the operation (409).
StudyInputError = jobs.JobInputError
StudyNotFoundError = jobs.JobNotFoundError
StudyStateError = jobs.JobStateError


# -- planning -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class PreparedStudy:
    """A checked and planned study request, nothing stored yet (`prepare_study`).

    Attributes
    ----------
    version : DatasetVersion
        The dataset version it runs on.
    base_vehicle : roadload.Vehicle
        The named vehicle before the overrides and vehicle factors.
    plan : roadload.StudyPlan
        Every variant with its resolved settings and effective vehicle.
    factors : list of dict
        The factors (``{"name", "levels"}``, each level typed as its setting), stored with the
        study.
    vehicle_id, reference_campaign_id : int or None
        As submitted.
    chunk_size : int
        Simulated customers per chunk unit.
    """

    version: DatasetVersion
    base_vehicle: CoreVehicle
    plan: StudyPlan
    factors: list[dict[str, Any]]
    vehicle_id: int | None
    reference_campaign_id: int | None
    chunk_size: int

    @property
    def variant_settings(self) -> list[dict[str, Any]]:
        """Every variant's resolved settings by canonical name (what the limits check)."""
        return [v.settings.to_dict() for v in self.plan.variants]


def _check_seed(seed: int | None) -> int:
    if seed is None:
        # 63 bits: fits PostgreSQL's signed BIGINT, and numpy accepts any non-negative int.
        return secrets.randbits(63)
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**63:
        raise StudyInputError(f"seed must be a whole number from 0 to 2**63-1, got {seed!r}")
    return seed


def _check_reference(session: Session, campaign_id: int | None) -> None:
    if campaign_id is None:
        return
    campaign = session.get(Campaign, campaign_id)
    if campaign is None:
        raise StudyNotFoundError(f"reference_campaign_id: no campaign {campaign_id}")
    if campaign.result_path is None:
        raise StudyInputError(
            f"reference_campaign_id: campaign {campaign_id} has no result (it has not "
            "succeeded); a reference must be a finished campaign"
        )


def _check_reference_fits(session: Session, campaign_id: int | None, plan: StudyPlan) -> None:
    """Refuse a reference whose pseudo-damages cannot be compared with the study's."""
    if campaign_id is None:
        return
    campaign = session.get(Campaign, campaign_id)
    assert campaign is not None  # `_check_reference` ran first
    base = plan.baseline.settings
    beta = campaign.settings.get("basquin_beta")
    if beta != base.basquin_beta:
        # Pseudo-damages of different β are in different units (`roadload.study_document`).
        raise StudyInputError(
            f"reference_campaign_id: campaign {campaign_id} has basquin_beta {beta}, the "
            f"study {base.basquin_beta:g}; a life ratio needs the same β"
        )
    missing = [c for c in base.criteria if c not in (campaign.settings.get("criteria") or ())]
    if missing:
        raise StudyInputError(
            f"reference_campaign_id: campaign {campaign_id} has no criterion {missing[0]!r}"
        )


def _check_variant_sizes(settings: Settings, plan: StudyPlan) -> None:
    """Apply the campaign service's N and M limits to every variant."""
    for variant in plan.variants:
        what = "the baseline" if variant.factor is None else f"variant {variant.index}"
        n = variant.settings.simulations_per_situation
        m = int(variant.settings.virtual_customers or 0)
        if n > settings.max_simulations_per_situation:
            raise StudyInputError(
                f"{what}: simulations_per_situation must be at most "
                f"{settings.max_simulations_per_situation} on this service (got {n})"
            )
        if m > settings.max_virtual_customers:
            raise StudyInputError(
                f"{what}: virtual_customers must be at most {settings.max_virtual_customers} "
                f"on this service (got {m})"
            )


def prepare_study(
    session: Session,
    settings: Settings,
    *,
    owner_id: int,
    factors: Sequence[Mapping[str, Any]],
    region: str | None = None,
    region_id: int | None = None,
    dataset_version_id: int | None = None,
    vehicle_id: int | None = None,
    vehicle_overrides: Mapping[str, Any] | None = None,
    seed: int | None = None,
    settings_overrides: Mapping[str, Any] | None = None,
    reference_campaign_id: int | None = None,
    chunk_size: int | None = None,
) -> PreparedStudy:
    """Check a study request and plan it; nothing is written.

    Parameters
    ----------
    session : sqlalchemy.orm.Session
        Read only.
    settings : Settings
        Data directory and the service's limits.
    owner_id : int
        Who asks (the vehicles they may use).
    factors : sequence of mapping
        ``{"name": <setting or vehicle factor>, "levels": [...]}``, one-at-a-time variations
        of the baseline (`roadload.factor_from_dict`).
    region, region_id, dataset_version_id
        The inputs, as for a campaign: an explicit version, or a region's latest.
    vehicle_id, vehicle_overrides
        The base vehicle and its overrides, as for a campaign.
    seed : int, optional
        The seed of every variant; a random one is drawn (and recorded) when omitted.
    settings_overrides : mapping, optional
        The baseline's campaign settings by canonical name.
    reference_campaign_id : int, optional
        A succeeded campaign the variants' life ratio is given to.
    chunk_size : int, optional
        Simulated customers per unit (default: a campaign's default for the largest N).

    Returns
    -------
    PreparedStudy

    Raises
    ------
    StudyInputError
        Invalid settings, factors, levels, vehicle overrides, seed or chunk size; more
        variants than ``max_study_variants``; a variant above the N or M limits; a reference
        that has not succeeded.
    StudyNotFoundError
        The region, version, vehicle or reference campaign does not exist.
    """
    version = resolve_version(session, region, region_id, dataset_version_id)
    base = core_vehicle(
        session, vehicle_id, owner_id, missing=StudyNotFoundError, invalid=StudyInputError
    )
    _check_reference(session, reference_campaign_id)
    variants = 1 + sum(len(f.get("levels") or ()) for f in factors)
    if variants > settings.max_study_variants:
        raise StudyInputError(
            f"factors: a study of {variants} variants (the baseline and one per level) is "
            f"above the limit of {settings.max_study_variants} on this service "
            "(ROADLOAD_MAX_STUDY_VARIANTS)"
        )
    parsed = []
    for i, factor in enumerate(factors):
        try:
            parsed.append(factor_from_dict(factor))
        except (ValueError, TypeError) as exc:
            raise StudyInputError(f"factors[{i}]: {exc}") from None
    seed = _check_seed(seed)
    dataset = load_version(version, settings.data_dir)
    try:
        # Unresolved: the plan resolves the region defaults of the baseline and of each
        # variant, as a campaign with that variant's settings would.
        baseline = CampaignSettings.from_dict(dict(settings_overrides or {}))
        plan = plan_study(
            dataset,
            base,
            baseline,
            seed,
            parsed,
            vehicle_overrides=dict(vehicle_overrides or {}),
        )
    except (ValueError, TypeError) as exc:
        raise StudyInputError(str(exc)) from None
    _check_variant_sizes(settings, plan)
    _check_reference_fits(session, reference_campaign_id, plan)
    largest = max(v.settings.simulations_per_situation for v in plan.simulating)
    size = default_chunk_size(largest) if chunk_size is None else chunk_size
    if not isinstance(size, int) or isinstance(size, bool) or size < 1:
        raise StudyInputError(f"chunk_size must be a whole number >= 1, got {chunk_size!r}")
    return PreparedStudy(
        version=version,
        base_vehicle=base,
        plan=plan,
        factors=[f.to_dict() for f in plan.factors],
        vehicle_id=vehicle_id,
        reference_campaign_id=reference_campaign_id,
        chunk_size=size,
    )


# -- creation -----------------------------------------------------------------------------------
def create_study(
    session: Session,
    settings: Settings,
    prepared: PreparedStudy,
    *,
    owner_id: int,
    name: str = "",
    enqueue: bool = True,
) -> Study:
    """Store a prepared study, commit, then send its chunks.

    Parameters
    ----------
    session : sqlalchemy.orm.Session
        Committed by this call (the commit precedes the send: a worker always finds the rows).
    settings : Settings
        The broker.
    prepared : PreparedStudy
        From `prepare_study`.
    owner_id : int
        The study's owner.
    name : str
        Free label.
    enqueue : bool
        False stores everything but sends nothing (``sent_at`` NULL), the state a crash
        between commit and send leaves; the reaper sends it later. For tests.

    Returns
    -------
    Study
        With its job queued and, when ``enqueue``, every chunk sent.
    """
    plan = prepared.plan
    plan_doc = plan.to_dict()
    units = chunk_units(plan_doc, prepared.chunk_size)
    job = Job(kind=JobKind.STUDY.value, status=JobStatus.QUEUED.value, owner_id=owner_id)
    session.add(job)
    session.flush()
    study = Study(
        name=name,
        owner_id=owner_id,
        dataset_version_id=prepared.version.id,
        vehicle_id=prepared.vehicle_id,
        vehicle_snapshot=prepared.base_vehicle.to_dict(),
        vehicle_overrides=dict(plan.vehicle_overrides),
        settings=plan.variants[0].settings.to_dict(),
        seed=plan.seed,
        factors=prepared.factors,
        plan=plan_doc,
        chunk_size=prepared.chunk_size,
        reference_campaign_id=prepared.reference_campaign_id,
        job_id=job.id,
    )
    session.add(study)
    session.flush()
    add_units(session, KIND, job, [(CHUNK, u.unit_index) for u in units] + [(AGGREGATE, 0)])
    record(
        session,
        owner_id,
        "study.create",
        study.id,
        variants=len(plan.variants),
        simulating=len(plan.simulating),
        factors=[f["name"] for f in prepared.factors],
    )
    # Commit before sending: a worker that picks a chunk up must find its rows.
    session.commit()
    if enqueue:
        # On a broker error the caller gets a queued study; the reaper sends the rest.
        send_new(session, settings, KIND, job.id)
        session.refresh(study)  # loaded again, should a retried record have expired it
    return study


# -- lookups, cancel, delete --------------------------------------------------------------------
def get_study(session: Session, study_id: int) -> Study:
    """Return study ``study_id``; `StudyNotFoundError` if missing."""
    return jobs.get_subject(session, Study, study_id, "study")


def cancel_study(session: Session, settings: Settings, study_id: int) -> Study:
    """Ask a study to stop; its running chunks notice between situations.

    Raises
    ------
    StudyNotFoundError
    StudyStateError
        It has already finished.
    """
    study = get_study(session, study_id)
    jobs.cancel(session, study.job_id, f"study {study_id}", StudyStateError)
    return study


def delete_study(session: Session, settings: Settings, study_id: int) -> None:
    """Delete a finished study, its job (and units) and its files.

    Raises
    ------
    StudyNotFoundError
    StudyStateError
        It is queued or running: its workers would write into a study that is gone.
    """
    study = get_study(session, study_id)
    jobs.delete_subject(session, study, f"study {study_id}", StudyStateError)
    # Files last: a failed commit must not leave a row whose files are gone.
    shutil.rmtree(settings.data_dir / study_dir(study_id), ignore_errors=True)


# -- status -------------------------------------------------------------------------------------
def _units_by_job(session: Session, job_ids: Sequence[int]) -> dict[int, list[JobUnit]]:
    out: dict[int, list[JobUnit]] = {i: [] for i in job_ids}
    if not job_ids:
        return out
    for unit in session.scalars(select(JobUnit).where(JobUnit.job_id.in_(job_ids))):
        out[unit.job_id].append(unit)
    return out


def _aggregation_weight(plan: Mapping[str, Any]) -> float:
    """Return the aggregation's expected share of a study's work, in [0, 1).

    `roadload_service.campaigns.status.population_weight` of one campaign simulating every
    simulating variant's kilometres (N × L summed) and building every variant's population
    (M summed): the same cost model as a campaign's progress bar.
    """
    variants = list(plan["variants"])
    km = sum(
        int(v["settings"]["simulations_per_situation"]) * float(v["settings"]["profile_length_km"])
        for v in variants
        if v["simulates"]
    )
    customers = sum(int(v["settings"].get("virtual_customers") or 0) for v in variants)
    baseline = variants[0]["settings"]
    return population_weight(
        {
            "simulations_per_situation": 1,
            "profile_length_km": km,
            "virtual_customers": customers,
            "criteria": baseline.get("criteria"),
        }
    )


def progress_of(study: Study, units: Sequence[JobUnit]) -> tuple[float, int, int]:
    """Return a study's progress in [0, 1], and its profiles simulated and to simulate.

    The simulation stage counts simulated profiles (customers × situations) over every
    simulating variant, each weighted by its profile length (the work per profile), the
    running chunks' own progress included; the aggregation's progress follows, weighted by
    `_aggregation_weight`.
    """
    plan_units = {u.unit_index: u for u in chunk_units(study.plan, study.chunk_size)}
    lengths = {
        int(v["index"]): float(v["settings"]["profile_length_km"]) for v in study.plan["variants"]
    }
    done_km = total_km = 0.0
    done_profiles = total_profiles = 0
    aggregate = 0.0
    for unit in units:
        if unit.name == AGGREGATE:
            aggregate = 1.0 if unit.finished_at is not None else float(unit.progress or 0.0)
            continue
        planned: ChunkUnit | None = plan_units.get(unit.index)
        if planned is None:
            continue
        profiles = planned.customers * N_SITUATIONS
        fraction = 1.0 if unit.finished_at is not None else float(unit.progress or 0.0)
        total_profiles += profiles
        done_profiles += profiles if unit.finished_at is not None else 0
        km = profiles * lengths.get(planned.variant, 0.0)
        total_km += km
        done_km += km * fraction
    simulated = done_km / total_km if total_km > 0 else 1.0
    weight = _aggregation_weight(study.plan)
    fraction = min(1.0, (1.0 - weight) * simulated + weight * aggregate)
    return fraction, done_profiles, total_profiles


def describe(
    study: Study, job: Job | None, units: Sequence[JobUnit], version: DatasetVersion, region: Region
) -> dict[str, Any]:
    """Return what the API shows of a study: inputs, plan, status, progress and ETA."""
    status = job.status if job is not None else JobStatus.FAILED.value
    progress, done, total = progress_of(study, units)
    if status == JobStatus.SUCCEEDED.value:
        progress, done = 1.0, total
    eta: float | None = None
    if job is not None and status == JobStatus.RUNNING.value and job.started_at is not None:
        if progress > 0:
            elapsed = (utcnow() - job.started_at).total_seconds()
            eta = max(0.0, elapsed * (1.0 - progress) / progress)
    variants = list(study.plan["variants"])
    return {
        "id": study.id,
        "name": study.name,
        "owner_id": study.owner_id,
        "owner_name": study.owner_name,
        "job_id": study.job_id,
        "status": status,
        "progress": progress,
        "eta_s": eta,
        "error": job.error if job is not None else "its job is gone",
        "attempts": job.attempts if job is not None else 0,
        "cancel_requested": job.cancel_requested if job is not None else False,
        "profiles_done": done,
        "profiles_total": total,
        "variants_total": len(variants),
        "variants_simulating": sum(1 for v in variants if v["simulates"]),
        "region": region.name,
        "region_id": version.region_id,
        "dataset_version_id": version.id,
        "dataset_version_number": version.number,
        "vehicle_id": study.vehicle_id,
        "vehicle": dict(study.vehicle_snapshot),
        "vehicle_overrides": dict(study.vehicle_overrides),
        "settings": dict(study.settings),
        "seed": int(study.seed),
        "factors": list(study.factors),
        "plan": dict(study.plan),
        "reference_campaign_id": study.reference_campaign_id,
        "created_at": study.created_at,
        "started_at": job.started_at if job is not None else None,
        "finished_at": job.finished_at if job is not None else None,
    }


def status_of(session: Session, study_id: int) -> dict[str, Any]:
    """Return `describe` of study ``study_id``.

    Raises
    ------
    StudyNotFoundError
    """
    study = get_study(session, study_id)
    job = session.get(Job, study.job_id) if study.job_id is not None else None
    units = units_of(session, job.id) if job is not None else []
    version = session.get(DatasetVersion, study.dataset_version_id)
    if version is None:  # RESTRICT forbids it; a readable error beats an AttributeError
        raise StudyStateError(f"study {study_id}: its dataset version is gone")
    return describe(study, job, units, version, version.region)


def list_studies(
    session: Session,
    *,
    limit: int,
    offset: int,
    status: str | None = None,
    region: str | None = None,
    owner_id: int | None = None,
) -> tuple[list[dict[str, Any]], int]:
    """Return a page of studies (newest first) as `describe` dicts, and their number.

    Three queries whatever the page size: the count, the page with its jobs, versions and
    regions, and the units behind the progress.
    """
    query = where_given(
        select(Study, Job, DatasetVersion, Region)
        .join(Job, Job.id == Study.job_id)
        .join(DatasetVersion, DatasetVersion.id == Study.dataset_version_id)
        .join(Region, Region.id == DatasetVersion.region_id),
        (Job.status, status),
        (Study.owner_id, owner_id),
        (Region.name, region),
    )
    total = count_of(session, query)
    rows = list(
        session.execute(
            query.order_by(Study.created_at.desc(), Study.id.desc()).limit(limit).offset(offset)
        ).tuples()
    )
    units = _units_by_job(session, [job.id for _, job, _, _ in rows])
    return [
        describe(study, job, units[job.id], version, reg) for study, job, version, reg in rows
    ], total


# -- results ------------------------------------------------------------------------------------
def _succeeded(session: Session, study: Study) -> None:
    if study.result_path is None:
        job = session.get(Job, study.job_id) if study.job_id is not None else None
        state = job.status if job is not None else "unknown"
        raise StudyStateError(
            f"study {study.id} has no result yet (status {state}); results exist once it has "
            "succeeded"
        )


def study_bytes(session: Session, settings: Settings, study: Study) -> bytes:
    """Return the study's study.json as stored.

    Raises
    ------
    StudyStateError
        It has not succeeded, or its file is missing.
    """
    _succeeded(session, study)
    try:
        return (settings.data_dir / study_relpath(study.id)).read_bytes()
    except FileNotFoundError:
        raise StudyStateError(f"study {study.id}: its study.json is missing") from None


def study_document(session: Session, settings: Settings, study: Study) -> dict[str, Any]:
    """Return the study's study.json, parsed."""
    doc: dict[str, Any] = json.loads(study_bytes(session, settings, study))
    return doc


def variant_path(session: Session, settings: Settings, study: Study, index: int) -> Path:
    """Return the path of variant ``index``'s result.json.

    Raises
    ------
    StudyNotFoundError
        The plan has no such variant.
    StudyStateError
        The study has not succeeded, or the file is missing.
    """
    indices = [int(v["index"]) for v in study.plan["variants"]]
    if index not in indices:
        raise StudyNotFoundError(
            f"study {study.id} has no variant {index} (variants {indices[0]}–{indices[-1]})"
        )
    _succeeded(session, study)
    path = settings.data_dir / variant_result_relpath(study.id, index)
    if not path.is_file():
        raise StudyStateError(f"study {study.id}: the result of variant {index} is missing")
    return path
