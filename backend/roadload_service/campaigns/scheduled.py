"""The campaign as a job kind: what the reaper needs to know of it (registered on import).

Its units are its `CampaignTask` rows: the chunks with no stored `CampaignChunk`, and once
every chunk is stored, the aggregation. Everything else — liveness, the broker probe, claims,
sends, attempt limits, cancellation — is `roadload_service.jobs.kinds`'.
"""

from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from roadload_service.campaigns.flows import KIND, task_what
from roadload_service.campaigns.models import (
    Campaign,
    CampaignChunk,
    CampaignTask,
    CampaignTaskKind,
)
from roadload_service.campaigns.service import done_chunks
from roadload_service.jobs.kinds import JobKindSpec, Pending, reap_kind, register
from roadload_service.jobs.models import Job
from roadload_service.jobs.queue import TASK_AGGREGATE, TASK_CHUNK
from roadload_service.jobs.units import Sessions
from roadload_service.settings import Settings


def pending(session: Session, job: Job) -> list[Pending]:
    """Return the campaign's chunks with no stored result, or else its aggregation."""
    campaign_id = session.scalar(select(Campaign.id).where(Campaign.job_id == job.id))
    if campaign_id is None:
        return []
    tasks = list(
        session.scalars(
            select(CampaignTask)
            .where(CampaignTask.campaign_id == campaign_id)
            .order_by(CampaignTask.kind.desc(), CampaignTask.chunk_index)
        )
    )
    done = done_chunks(session, campaign_id)
    chunks = [
        t for t in tasks if t.kind == CampaignTaskKind.CHUNK.value and t.chunk_index not in done
    ]
    # Chunks first; the aggregation only once every chunk is stored, ready since the last was.
    chosen = chunks or [t for t in tasks if t.kind == CampaignTaskKind.AGGREGATE.value]
    ready_at = None
    if not chunks:
        ready_at = session.scalar(
            select(func.max(CampaignChunk.created_at)).where(
                CampaignChunk.campaign_id == campaign_id
            )
        )
    out = []
    for task in chosen:
        chunk = task.kind == CampaignTaskKind.CHUNK.value
        out.append(
            Pending(
                unit=task,
                task=TASK_CHUNK if chunk else TASK_AGGREGATE,
                args=(campaign_id, task.chunk_index) if chunk else (campaign_id,),
                sent_key="chunks_sent" if chunk else "aggregations_sent",
                what=task_what(
                    task.kind, task.chunk_index, task.first_customer, task.last_customer
                ),
                label=task.kind,
                ready_at=None if chunk else ready_at,
            )
        )
    return out


CAMPAIGNS = register(
    JobKindSpec(
        name=KIND,
        model=CampaignTask,
        pending=pending,
        examined_key="campaigns",
        failed_key="failed",
        cancelled_key="cancelled",
        sent_keys=("chunks_sent", "aggregations_sent"),
    )
)


def reap(sessions: Sessions, settings: Settings, *, stale_after_s: float) -> dict[str, int]:
    """Reconcile the active campaigns with reality (`roadload_service.jobs.kinds.reap_kind`).

    Returns
    -------
    dict
        Counts: ``campaigns`` examined, ``chunks_sent``, ``aggregations_sent``, ``failed``,
        ``cancelled``.
    """
    return reap_kind(sessions, settings, CAMPAIGNS, stale_after_s=stale_after_s)
