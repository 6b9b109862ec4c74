"""Campaign status and progress as the API and dashboard show them.

The progress covers both stages of a campaign: the simulations (the fraction of simulated
customers done, the running chunks' own progress included) and the population stage (the
aggregation task's progress, which the core reports stage by stage), each weighted by its
expected share of the work (`population_weight`). The ETA extrapolates it from the job's start.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from roadload import N_SITUATIONS
from roadload_service.campaigns.models import (
    Campaign,
    CampaignChunk,
    CampaignTask,
    CampaignTaskKind,
)
from roadload_service.campaigns.service import get_campaign, get_job
from roadload_service.db import utcnow
from roadload_service.jobs.models import Job, JobStatus


@dataclass(frozen=True)
class _ChunkState:
    """What the progress of one chunk needs from its task row."""

    chunk_index: int
    first_customer: int
    last_customer: int
    progress: float


# Seconds of one core per simulated kilometre (about 15 ms a 20 km profile at the defaults,
# docs/road_model.md) and per virtual customer and criterion in the population stage (about
# 2.5 µs: 5 s for 10⁶ customers and two criteria, docs/campaign.md). Only their ratio matters:
# it splits the progress bar between the stages, it promises no time.
_SIMULATION_S_PER_KM = 0.75e-3
_POPULATION_S_PER_CUSTOMER = 2.5e-6


def population_weight(settings: dict[str, Any]) -> float:
    """Return the population stage's expected share of a campaign's work, in [0, 1).

    ``settings`` are the campaign's stored (resolved) settings: N, L, M and the criteria. A
    paper-sized campaign (N = 50, L = 20 km, M = 2 000) gets 0.1 %; a million customers on
    2 km profiles about 80 %.
    """
    n = int(settings.get("simulations_per_situation", 1))
    length = float(settings.get("profile_length_km", 0.0))
    m = int(settings.get("virtual_customers") or 0)
    criteria = len(settings.get("criteria") or ()) or 1
    simulation = n * N_SITUATIONS * length * _SIMULATION_S_PER_KM
    population = m * criteria * _POPULATION_S_PER_CUSTOMER
    total = simulation + population
    return population / total if total > 0 else 0.0


def _simulated(campaign: Campaign, done: set[int], chunks: list[_ChunkState]) -> float:
    n = int(campaign.settings["simulations_per_situation"])
    customers = 0.0
    for task in chunks:
        size = task.last_customer - task.first_customer + 1
        customers += size * (1.0 if task.chunk_index in done else task.progress)
    return min(1.0, customers / max(n, 1))


def _fraction(
    campaign: Campaign, done: set[int], chunks: list[_ChunkState], aggregate: float
) -> float:
    weight = population_weight(campaign.settings)
    simulated = _simulated(campaign, done, chunks)
    return min(1.0, (1.0 - weight) * simulated + weight * min(1.0, max(0.0, aggregate)))


def _task_states(
    session: Session, campaign_ids: list[int]
) -> tuple[dict[int, list[_ChunkState]], dict[int, float]]:
    """Return the chunk task states and the aggregation's progress of campaigns, in one query."""
    states: dict[int, list[_ChunkState]] = {i: [] for i in campaign_ids}
    aggregate: dict[int, float] = dict.fromkeys(campaign_ids, 0.0)
    rows = session.execute(
        select(
            CampaignTask.campaign_id,
            CampaignTask.kind,
            CampaignTask.chunk_index,
            CampaignTask.first_customer,
            CampaignTask.last_customer,
            CampaignTask.progress,
        ).where(CampaignTask.campaign_id.in_(campaign_ids))
    )
    for cid, kind, index, first, last, progress in rows:
        if kind == CampaignTaskKind.AGGREGATE.value:
            aggregate[cid] = float(progress or 0.0)
        else:
            states[cid].append(_ChunkState(index, first, last, progress))
    return states, aggregate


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


def simulated_fraction(session: Session, campaign: Campaign) -> tuple[float, int]:
    """Return the campaign's progress (both stages, weighted), and its stored chunks."""
    done = _done_chunk_sets(session, [campaign.id])[campaign.id]
    chunks, aggregate = _task_states(session, [campaign.id])
    return _fraction(campaign, done, chunks[campaign.id], aggregate[campaign.id]), len(done)


def campaign_status(session: Session, campaign_id: int) -> dict[str, Any]:
    """Return the campaign's status as the API and dashboard show it.

    Returns
    -------
    dict
        ``status`` (queued, running, succeeded, failed, cancelled), ``progress`` in [0, 1]
        (simulations and population stage, weighted by their expected work; 1 once
        succeeded), ``chunks_done``,
        ``chunks_total``, ``eta_s`` (None unless running with some progress), ``error``,
        ``attempts``, ``cancel_requested`` and the ``created_at``, ``started_at``,
        ``heartbeat_at``, ``finished_at`` timestamps (aware UTC datetimes or None).

    Raises
    ------
    CampaignNotFoundError
        No such campaign.
    """
    campaign = get_campaign(session, campaign_id)
    job = get_job(session, campaign)
    progress, chunks_done = simulated_fraction(session, campaign)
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
    chunks, aggregate = _task_states(session, unfinished) if unfinished else ({}, {})
    out = {}
    for campaign, job in campaigns:
        states = chunks.get(campaign.id)
        progress = (
            _fraction(campaign, done[campaign.id], states, aggregate[campaign.id])
            if states is not None
            else 1.0
        )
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
