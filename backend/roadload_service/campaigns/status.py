"""Campaign status and progress as the API and dashboard show them.

The progress is the fraction of simulated customers done, the running chunks' own progress
included; the ETA extrapolates it from the job's start.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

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


def simulated_fraction(session: Session, campaign: Campaign) -> tuple[float, int]:
    """Return the fraction of the campaign's customers simulated, and its stored chunks."""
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
