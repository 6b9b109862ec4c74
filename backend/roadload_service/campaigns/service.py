"""Campaigns: creation, lookups and errors (ARCHITECTURE.md, Jobs).

A campaign is a job kind of `roadload_service.jobs`: its units of work are its chunk tasks and
its aggregation (`CampaignTask` rows). The parts live where they are used:

* this module: `create_campaign` validates, resolves and commits a queued `Job`, the `Campaign`
  and its task plan (one `CampaignTask` per chunk of customers, each with its task id chosen,
  plus one for the aggregation), *then* sends every chunk and records the sends. A crash
  between the commit and the send leaves ``sent_at`` NULL, which the reaper repairs;
* `roadload_service.campaigns.status`: status, progress and ETA;
* `roadload_service.campaigns.flows`: the worker bodies (a chunk, the aggregation);
* `roadload_service.campaigns.scheduled`: the kind's declaration for the reaper.

A chunk's random draws depend only on the seed and its customers' indices, so whatever the
chunking, the redeliveries or the number of workers, the result equals ``roadload campaign run``.
"""

from __future__ import annotations

import json
import logging
import math
import secrets
from collections.abc import Mapping
from contextlib import nullcontext
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

# Every table, so relationships and foreign keys to users, vehicles... resolve in a worker
# process that imports nothing else of the service.
import roadload_service.models  # noqa: F401
from roadload import VEHICLE_FACTORS, CampaignSettings, SettingsError, effective_vehicle
from roadload import Vehicle as CoreVehicle
from roadload_service.audit.service import record
from roadload_service.campaigns.models import (
    Campaign,
    CampaignChunk,
    CampaignTask,
    CampaignTaskKind,
)
from roadload_service.datasets.models import DatasetVersion, Region
from roadload_service.datasets.service import NotFoundError, get_version, load_version
from roadload_service.faults import crash_point
from roadload_service.jobs import service as jobs
from roadload_service.jobs.models import Job, JobKind, JobStatus
from roadload_service.jobs.queue import TASK_CHUNK
from roadload_service.jobs.units import Send, new_task_id, send_and_record
from roadload_service.settings import Settings
from roadload_service.vehicles.service import core_vehicle

log = logging.getLogger(__name__)

SessionFactory = sessionmaker[Session]

MAX_DEFAULT_CHUNKS = 64
"""Chunks of a campaign when no chunk size is given: enough to keep many workers busy, few
enough that per-task overhead (a few database round trips) stays negligible."""


# The job protocol's errors, under the names this kind's callers use: invalid settings,
# vehicle or sizes (422); no campaign, or no dataset version, region or vehicle it names (404);
# not in a status that allows the operation (409).
CampaignInputError = jobs.JobInputError
CampaignNotFoundError = jobs.JobNotFoundError
CampaignStateError = jobs.JobStateError


# -- lookups ------------------------------------------------------------------------------------
def get_campaign(session: Session, campaign_id: int) -> Campaign:
    """Return campaign ``campaign_id``; `CampaignNotFoundError` if missing."""
    return jobs.get_subject(session, Campaign, campaign_id, "campaign")


def get_job(session: Session, campaign: Campaign) -> Job:
    """Return the campaign's job; `CampaignStateError` if it has none."""
    job = session.get(Job, campaign.job_id) if campaign.job_id is not None else None
    if job is None:
        raise CampaignStateError(f"campaign {campaign.id} has no job")
    return job


def done_chunks(session: Session, campaign_id: int) -> set[int]:
    """Return the indices of the campaign's stored chunks."""
    return set(
        session.scalars(
            select(CampaignChunk.chunk_index).where(CampaignChunk.campaign_id == campaign_id)
        )
    )


def chunk_plan(n: int, chunk_size: int) -> list[tuple[int, int]]:
    """Return the inclusive customer ranges of chunks of ``chunk_size`` over customers 0..n−1."""
    return [(a, min(a + chunk_size, n) - 1) for a in range(0, n, chunk_size)]


def default_chunk_size(n: int) -> int:
    """Return the chunk size used when none is given: at most `MAX_DEFAULT_CHUNKS` chunks."""
    return max(1, math.ceil(n / MAX_DEFAULT_CHUNKS))


# -- creation -----------------------------------------------------------------------------------
def resolve_version(
    session: Session,
    region: str | None,
    region_id: int | None,
    dataset_version_id: int | None,
) -> DatasetVersion:
    """Return the dataset version a job names: by id, else its region's latest (by id or name).

    Shared by every kind that runs on a region's data (campaigns, studies).

    Raises
    ------
    CampaignNotFoundError
        No such version or region.
    CampaignInputError
        The version belongs to another region than the one named, or nothing is named.
    """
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
        raise CampaignInputError("give a region or a dataset version", field="region")
    try:
        return get_version(session, region)
    except NotFoundError as exc:
        raise CampaignNotFoundError(str(exc)) from None


def _base_vehicle(session: Session, vehicle_id: int | None, owner_id: int) -> CoreVehicle:
    return core_vehicle(
        session, vehicle_id, owner_id, missing=CampaignNotFoundError, invalid=CampaignInputError
    )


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
        between commit and send; the reaper sends it later. Tests use it.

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
    version = resolve_version(session, region, region_id, dataset_version_id)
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
        effective = effective_vehicle(base_vehicle, overrides, resolved)
    except (ValueError, TypeError) as exc:
        # A SettingsError names its settings; other errors of the vehicle's checks do not.
        named = exc if isinstance(exc, SettingsError) else None
        raise CampaignInputError(
            str(exc),
            field=named.field if named else None,
            errors=named.errors if named else None,
        ) from None
    n = resolved.simulations_per_situation
    m = int(resolved.virtual_customers or 0)
    if n > settings.max_simulations_per_situation:
        raise CampaignInputError(
            f"simulations_per_situation must be at most {settings.max_simulations_per_situation}"
            f" on this service (got {n})",
            field="simulations_per_situation",
        )
    if m > settings.max_virtual_customers:
        raise CampaignInputError(
            f"virtual_customers must be at most {settings.max_virtual_customers} on this service"
            f" (got {m})",
            field="virtual_customers",
        )
    if seed is None:
        # 63 bits: fits PostgreSQL's signed BIGINT, and numpy accepts any non-negative int.
        seed = secrets.randbits(63)
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**63:
        raise CampaignInputError(
            f"seed must be a whole number from 0 to 2**63-1, got {seed!r}", field="seed"
        )
    size = default_chunk_size(n) if chunk_size is None else chunk_size
    if not isinstance(size, int) or isinstance(size, bool) or size < 1:
        raise CampaignInputError(
            f"chunk_size must be a whole number >= 1, got {chunk_size!r}", field="chunk_size"
        )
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
                # Chosen before the send: the reaper recognises the message in the broker
                # even if this process dies before the send is recorded.
                celery_task_id=new_task_id(),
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
    record(
        session,
        owner_id,
        "campaign.create",
        campaign.id,
        dataset_version_id=version.id,
        parent_id=parent_id,
        simulations_per_situation=n,
    )
    # Commit before sending: a worker that picks a chunk up must find its rows.
    session.commit()
    crash_point("campaign.after_commit")
    if enqueue:
        sends = [
            Send(task.id, TASK_CHUNK, (campaign.id, task.chunk_index), task.celery_task_id)
            for task in session.scalars(
                select(CampaignTask)
                .where(
                    CampaignTask.campaign_id == campaign.id,
                    CampaignTask.kind == CampaignTaskKind.CHUNK.value,
                )
                .order_by(CampaignTask.chunk_index)
            )
            if task.celery_task_id is not None
        ]
        session.commit()  # end the read: the sends are recorded in a transaction of their own
        # One record for all the sends: with SQLite's single writer a transaction per message
        # queued the request behind every worker commit. The campaign is committed: on a
        # broker error the caller gets a queued campaign and the reaper sends the rest.
        send_and_record(lambda: nullcontext(session), settings, CampaignTask, job.id, sends)
        session.refresh(campaign)  # loaded again, should a retried record have expired it
    return campaign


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
        (its snapshot, parent overrides and vehicle factors included; the variant's vehicle
        factor settings are then 1), e.g. ``{"tyre_stiffness_factor": 1.25}``.
    vehicle_id : int, optional
        Another vehicle to run the same roads with.

    Raises
    ------
    CampaignNotFoundError, CampaignInputError
        As for `create_campaign`.
    """
    parent = get_campaign(session, campaign_id)
    version = session.get(DatasetVersion, parent.dataset_version_id)
    if version is None:
        raise CampaignNotFoundError(f"campaign {campaign_id}: its dataset version is gone")
    variant_settings = dict(parent.settings)
    if vehicle_id is not None:
        base = _base_vehicle(session, vehicle_id, owner_id)
    else:
        base = CoreVehicle.from_dict(parent.vehicle_snapshot)
        # The snapshot has the parent's vehicle factors applied already: the variant keeps
        # them in its vehicle and sets them to 1, so that they are not applied twice.
        variant_settings.update(dict.fromkeys(VEHICLE_FACTORS, 1.0))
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
        settings_overrides=variant_settings,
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
    campaign = get_campaign(session, campaign_id)
    jobs.cancel(session, campaign.job_id, f"campaign {campaign_id}", CampaignStateError)
    return campaign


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
