"""Remove files that no row names: what a crash between a file and its row leaves behind.

Files are written before their rows are committed (the row must never name a missing file), so
a process killed in between leaves a file without a row: a partial upload's temporary file, an
upload renamed into place whose row never committed, a chunk's arrays written just before its
campaign was cancelled or deleted, a temporary file of an atomic write. None is ever read again;
the sweeper deletes them once they are older than a threshold, so a file whose row is being
committed right now (or an upload still streaming) is never touched. The workers' reaper thread
runs it; ``roadload db sweep`` runs it once.

Each run also deletes rows that have outlived their use: revocations of tokens that have expired
anyway, rate-limit buckets that are full again, idempotency keys past their retention and the
expired leases of event streams (`purge_expired_rows`).
"""

from __future__ import annotations

import logging
import shutil
import time
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from roadload_service.api.idempotency import purge_expired_keys
from roadload_service.api.limits import purge_idle_buckets
from roadload_service.auth.service import purge_expired_revocations
from roadload_service.auth.streams import purge_expired_streams
from roadload_service.campaigns.models import Campaign, CampaignChunk
from roadload_service.campaigns.storage import CAMPAIGN_DIR
from roadload_service.db import run_transaction
from roadload_service.jobs import service as jobs
from roadload_service.jobs.models import Job
from roadload_service.measurements.models import Measurement
from roadload_service.measurements.storage import MEASUREMENT_DIR
from roadload_service.schedules.models import Schedule
from roadload_service.schedules.storage import SCHEDULE_DIR
from roadload_service.settings import Settings
from roadload_service.studies.models import Study
from roadload_service.studies.storage import STUDY_DIR

log = logging.getLogger(__name__)

TEMPORARY_SUFFIXES = (".tmp", ".part")
"""Suffixes of files being written under a temporary name (uploads, chunks, results)."""


def _older(path: Path, cutoff: float) -> bool:
    try:
        return path.stat().st_mtime < cutoff
    except FileNotFoundError:  # removed meanwhile by whoever owned it
        return False


def _remove(path: Path) -> int:
    try:
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink()
    except FileNotFoundError:
        return 0
    return 1


def _sweep_job_dirs(parent: Path, ids: set[int], cutoff: float) -> tuple[int, int]:
    """Sweep ``parent/<id>/``: old directories of no row, old temporary files in the others.

    Returns
    -------
    tuple of int
        Directories removed, temporary files removed.
    """
    dirs = temporary = 0
    if not parent.is_dir():
        return dirs, temporary
    for directory in parent.iterdir():
        if not directory.is_dir():
            continue
        job_id = int(directory.name) if directory.name.isdigit() else None
        if job_id is None or job_id not in ids:
            if _older(directory, cutoff):
                dirs += _remove(directory)
            continue
        for path in directory.rglob("*"):
            if path.is_file() and path.name.endswith(TEMPORARY_SUFFIXES) and _older(path, cutoff):
                temporary += _remove(path)
    return dirs, temporary


def purge_expired_rows(session_factory: sessionmaker[Session]) -> dict[str, int]:
    """Delete expired revocations, idle rate buckets and old idempotency keys, in one transaction.

    Returns
    -------
    dict
        Rows deleted: ``revocations``, ``rate_buckets``, ``idempotency_keys``,
        ``event_streams`` (leases of streams whose API process died).
    """

    def purge(session: Session) -> dict[str, int]:
        return {
            "revocations": purge_expired_revocations(session),
            "rate_buckets": purge_idle_buckets(session),
            "idempotency_keys": purge_expired_keys(session),
            "event_streams": purge_expired_streams(session),
        }

    return run_transaction(session_factory, purge)


def sweep_orphans(
    session_factory: sessionmaker[Session], settings: Settings, *, min_age_s: float
) -> dict[str, int]:
    """Delete files under the data directory that no row names and that are old enough.

    Parameters
    ----------
    session_factory : sessionmaker
        Sessions of the application database.
    settings : Settings
        Its ``data_dir`` is swept.
    min_age_s : float
        Only files (and campaign directories) last modified longer ago than this go, s.

    Returns
    -------
    dict
        Counts removed: ``temporary`` files, ``measurements`` without a row, ``chunks``
        without a row of a finished campaign, ``campaign_dirs`` without a campaign,
        ``study_dirs`` without a study, ``schedule_dirs`` without a schedule.
    """
    try:
        purged = purge_expired_rows(session_factory)
        if any(purged.values()):
            log.info("sweeper: purged %s", purged)
    except Exception:  # a failed purge must not keep the files from being swept
        log.exception("sweeper: purging expired rows failed")
    cutoff = time.time() - min_age_s
    report = {
        "temporary": 0,
        "measurements": 0,
        "chunks": 0,
        "campaign_dirs": 0,
        "study_dirs": 0,
        "schedule_dirs": 0,
    }
    root = settings.data_dir
    with session_factory() as session:
        stored = set(session.scalars(select(Measurement.stored_path)))
        campaigns: dict[int, str | None] = {
            cid: status
            for cid, status in session.execute(
                select(Campaign.id, Job.status).outerjoin(Job, Job.id == Campaign.job_id)
            )
        }
        chunk_files = set(session.scalars(select(CampaignChunk.result_path)))
        studies = set(session.scalars(select(Study.id)))
        schedules = set(session.scalars(select(Schedule.id)))

    measurements = root / MEASUREMENT_DIR
    if measurements.is_dir():
        for path in measurements.iterdir():
            if not path.is_file() or not _older(path, cutoff):
                continue
            if path.name.endswith(TEMPORARY_SUFFIXES):
                report["temporary"] += _remove(path)
            elif f"{MEASUREMENT_DIR}/{path.name}" not in stored:
                report["measurements"] += _remove(path)

    campaign_root = root / CAMPAIGN_DIR
    if campaign_root.is_dir():
        for directory in campaign_root.iterdir():
            if not directory.is_dir():
                continue
            cid = int(directory.name) if directory.name.isdigit() else None
            if cid is None or cid not in campaigns:
                if _older(directory, cutoff):
                    report["campaign_dirs"] += _remove(directory)
                continue
            active = campaigns[cid] in jobs.ACTIVE
            for path in directory.rglob("*"):
                if not path.is_file() or not _older(path, cutoff):
                    continue
                relative = path.relative_to(root).as_posix()
                if path.name.endswith(TEMPORARY_SUFFIXES):
                    report["temporary"] += _remove(path)
                elif (
                    not active  # a running campaign writes a chunk's file before its row
                    and path.parent.name == "chunks"
                    and relative not in chunk_files
                ):
                    report["chunks"] += _remove(path)
    # A study's chunks have no rows (its units' finished_at says what is stored), nor has a
    # schedule's schedule.json before its row names it, so only the directories of deleted
    # studies and schedules and cut-short atomic writes are orphans there.
    for directory_name, ids, key in (
        (STUDY_DIR, studies, "study_dirs"),
        (SCHEDULE_DIR, schedules, "schedule_dirs"),
    ):
        removed, temporary = _sweep_job_dirs(root / directory_name, ids, cutoff)
        report[key] += removed
        report["temporary"] += temporary
    if any(report.values()):
        log.info("sweeper: removed %s", report)
    return report
