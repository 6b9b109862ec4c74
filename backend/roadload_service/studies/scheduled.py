"""The study as a job kind (registered on import): chunk units, then one aggregation.

A study's units are `JobUnit` rows of its job: one ``chunk`` per (simulating variant, chunk of
its simulated customers), numbered across the variants in the plan's order, and one
``aggregate``. Which customers a chunk unit holds follows from the stored plan and chunk size
alone (`chunk_units`), so the rows carry no ranges. The reaper's decisions, the claim and the
send are `roadload_service.jobs.kinds`'; this module declares only the tasks and their
arguments.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from roadload_service.campaigns.service import chunk_plan
from roadload_service.jobs.kinds import (
    JobKindSpec,
    Pending,
    UnitKind,
    pending_units,
    reap_kind,
    register,
)
from roadload_service.jobs.models import Job, JobKind, JobStatus, JobUnit
from roadload_service.jobs.queue import TASK_STUDY_AGGREGATE, TASK_STUDY_CHUNK
from roadload_service.jobs.units import Sessions
from roadload_service.settings import Settings
from roadload_service.studies.models import Study

CHUNK = "chunk"
"""The unit name of a chunk of one simulating variant's customers."""
AGGREGATE = "aggregate"
"""The unit name of the study's aggregation (every variant's result, then study.json)."""


@dataclass(frozen=True)
class ChunkUnit:
    """Which customers of which variant one chunk unit simulates.

    Attributes
    ----------
    unit_index : int
        The unit's ``JobUnit.index``.
    variant : int
        The variant's index in the plan (0: the baseline).
    chunk : int
        The chunk's index within its variant.
    first, last : int
        Inclusive range of simulated-customer indices.
    """

    unit_index: int
    variant: int
    chunk: int
    first: int
    last: int

    @property
    def customers(self) -> int:
        """Simulated customers of the chunk."""
        return self.last - self.first + 1


def chunk_units(plan: Mapping[str, Any], chunk_size: int) -> list[ChunkUnit]:
    """Return the chunk units of a study's plan: each simulating variant's chunks, in order.

    Parameters
    ----------
    plan : mapping
        `roadload.StudyPlan.to_dict` (its ``variants``, each with ``index``, ``simulates``
        and the resolved ``settings``).
    chunk_size : int
        Simulated customers per chunk (each variant's last chunk may hold fewer), cut as a
        campaign's (`roadload_service.campaigns.service.chunk_plan`).
    """
    units: list[ChunkUnit] = []
    for variant in plan["variants"]:
        if not variant["simulates"]:
            continue
        n = int(variant["settings"]["simulations_per_situation"])
        for chunk, (first, last) in enumerate(chunk_plan(n, chunk_size)):
            units.append(ChunkUnit(len(units), int(variant["index"]), chunk, first, last))
    return units


def _args(session: Session, job: Job, unit: JobUnit) -> tuple[Any, ...]:
    study_id = session.scalar(select(Study.id).where(Study.job_id == job.id))
    return (study_id, unit.index) if unit.name == CHUNK else (study_id,)


KIND = UnitKind(
    name=JobKind.STUDY.value,
    tasks={CHUNK: TASK_STUDY_CHUNK, AGGREGATE: TASK_STUDY_AGGREGATE},
    args=_args,
    aggregate=AGGREGATE,
    noun="study",
    sent_keys={CHUNK: "study_chunks_sent", AGGREGATE: "study_aggregations_sent"},
)


def unit_what(planned: ChunkUnit) -> str:
    """Return a chunk unit in words (for errors)."""
    return (
        f"chunk {planned.chunk} of variant {planned.variant} "
        f"(simulated customers {planned.first}–{planned.last})"
    )


def pending(session: Session, job: Job) -> list[Pending]:
    """Return the study's unfinished chunk units, or else its aggregation.

    `roadload_service.jobs.kinds.pending_units`, with each chunk named by its variant and
    customers, and the aggregation ready (its sender's grace counted) from when the last
    chunk was stored, as a campaign's.
    """
    items = pending_units(KIND, session, job)
    study = session.scalar(select(Study).where(Study.job_id == job.id))
    if study is None:
        return items
    planned = {u.unit_index: u for u in chunk_units(study.plan, study.chunk_size)}
    out = []
    for item in items:
        unit = item.unit
        if isinstance(unit, JobUnit) and unit.name == CHUNK and unit.index in planned:
            item = replace(item, what=unit_what(planned[unit.index]))
        elif isinstance(unit, JobUnit) and unit.name == AGGREGATE:
            ready_at = session.scalar(
                select(func.max(JobUnit.finished_at)).where(
                    JobUnit.job_id == job.id, JobUnit.name == CHUNK
                )
            )
            item = replace(item, ready_at=ready_at)
        out.append(item)
    return out


# Declared here rather than by `unit_kind_spec`, whose counters would read "studys".
STUDIES = register(
    JobKindSpec(
        name=KIND.name,
        model=JobUnit,
        pending=pending,
        examined_key="studies",
        failed_key=f"studies_{JobStatus.FAILED.value}",
        cancelled_key=f"studies_{JobStatus.CANCELLED.value}",
        sent_keys=tuple(KIND.sent_keys.values()),
    )
)


def reap(sessions: Sessions, settings: Settings, *, stale_after_s: float) -> dict[str, int]:
    """Reconcile the active studies with reality (`roadload_service.jobs.kinds.reap_kind`).

    Returns
    -------
    dict
        Counts: ``studies`` examined, ``study_chunks_sent``, ``study_aggregations_sent``,
        ``studies_failed``, ``studies_cancelled``.
    """
    return reap_kind(sessions, settings, STUDIES, stale_after_s=stale_after_s)
