"""Road estimations as background jobs: creation, the worker body, the reaper, acceptance.

The flow (ARCHITECTURE.md, Jobs; a single-task job):

1. `create_estimation` checks the measurement (parsed, its channel map fitting the file), the
   vehicle and the options, commits a queued `Job` with its `Estimation`, *then* sends the task
   by name and records ``sent_at``. A crash between the commit and the send leaves ``sent_at``
   NULL, which `reap` repairs.
2. `run_estimation` (a worker) counts an attempt, reads the stored file with the core readers,
   runs `roadload.estimate_road` while a thread beats the job's heartbeat, writes the profile
   to an ``.npz`` file and marks the job succeeded with the statistics, in one transaction.
   A bad file or channel set fails the job at once with the core's one-line message: another
   attempt would give the same answer.
3. `reap` re-sends an estimation never sent, or whose attempt's heartbeat went stale, and
   fails it with a readable error once its attempts are used up. It reads only estimation jobs,
   so the campaigns' reaper and this one never judge each other's tasks.
4. `accept_estimation` makes a succeeded estimation evidence for its measurement's region and
   road type; `version_from_estimations` turns the accepted evidence of a region into a new
   immutable dataset version.
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from kombu.exceptions import KombuError
from sqlalchemy import func, select, update
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, sessionmaker

# Every table, so foreign keys to users, vehicles, regions resolve in a worker process.
import roadload_service.models  # noqa: F401
from roadload import (
    DEFAULT_VEHICLE,
    PAYLOADS,
    ROAD_TYPES,
    ChannelMap,
    MeasurementError,
    ObservabilityError,
    estimate_road,
)
from roadload import Vehicle as CoreVehicle
from roadload_service.audit.service import record
from roadload_service.datasets import catalog
from roadload_service.datasets.models import DatasetVersion, Region
from roadload_service.datasets.service import create_dataset_version
from roadload_service.db import run_transaction, utcnow
from roadload_service.estimations.models import Estimation
from roadload_service.faults import crash_point
from roadload_service.jobs import service as jobs
from roadload_service.jobs.models import Job, JobKind, JobStatus
from roadload_service.jobs.queue import TASK_ESTIMATION, send_task
from roadload_service.measurements import parsing
from roadload_service.measurements.models import Measurement
from roadload_service.settings import Settings
from roadload_service.vehicles.models import Vehicle as VehicleRow

log = logging.getLogger(__name__)

SessionFactory = sessionmaker[Session]

ESTIMATION_DIR = "estimations"
"""Sub-directory of the data directory holding the estimated profiles, one ``.npz`` each."""

DEFAULT_STALE_AFTER_S = 120.0
"""An attempt whose last sign of life (send or heartbeat) is older than this counts as dead."""

NEVER_SENT_GRACE_S = 30.0
"""A job committed but not yet sent is left to its creator this long (at most the staleness
threshold) before the reaper sends it, so the two rarely both send it."""

BROKER_ERRORS: tuple[type[BaseException], ...] = (KombuError, OSError)
"""What a send raises when the broker is unreachable (after kombu's own retries)."""


class EstimationInputError(ValueError):
    """The request cannot be estimated (measurement, channel map, vehicle, options): a 422."""


class EstimationNotFoundError(LookupError):
    """No estimation (or measurement, vehicle, region it names) with that id."""


class EstimationStateError(jobs.JobStateError):
    """The estimation is not in a state that allows the operation: a 409."""


class _Cancelled(Exception):
    """Raised from the progress callback when the job's cancel flag is set."""


# Every unit of work of a worker is short and retried as a whole (db.run_transaction).
_transaction = run_transaction


# -- creation -----------------------------------------------------------------------------------
def get_estimation(session: Session, estimation_id: int) -> Estimation:
    """Return estimation ``estimation_id``; `EstimationNotFoundError` if missing."""
    row = session.get(Estimation, estimation_id)
    if row is None:
        raise EstimationNotFoundError(f"no estimation {estimation_id}")
    return row


def _vehicle(session: Session, vehicle_id: int | None, owner_id: int) -> CoreVehicle:
    if vehicle_id is None:
        return DEFAULT_VEHICLE
    row = session.get(VehicleRow, vehicle_id)
    # Someone else's private vehicle is reported as missing: its existence is not the
    # caller's business (as for campaigns).
    if row is None or row.owner_id not in (None, owner_id):
        raise EstimationNotFoundError(f"no vehicle {vehicle_id}")
    try:
        return row.to_core()
    except ValueError as exc:
        raise EstimationInputError(f"vehicle {vehicle_id}: {exc}") from None


def create_estimation(
    session: Session,
    settings: Settings,
    *,
    owner_id: int,
    measurement_id: int,
    vehicle_id: int | None = None,
    payload: str = "0%",
    smoother: bool = False,
    time_varying: bool = False,
    enqueue: bool = True,
) -> Estimation:
    """Check and store an estimation request, commit, then send its task.

    Parameters
    ----------
    session : sqlalchemy.orm.Session
        Committed by this call, before the send (a worker always finds the rows).
    settings : Settings
        The broker.
    owner_id : int
        Who asks.
    measurement_id : int
        A parsed measurement; its channel map (or, without one, the default channel names)
        must fit the file.
    vehicle_id : int, optional
        A shared vehicle or one of the owner's; default: roadload's default vehicle.
    payload : {"0%", "50%", "100%"}
        Payload of the recording (the sprung mass of the filter's model).
    smoother, time_varying : bool
        `roadload.estimate_road` options.
    enqueue : bool
        False stores everything but sends nothing (``sent_at`` stays NULL), as after a crash
        between commit and send; `reap` sends it later. Tests use it.

    Returns
    -------
    Estimation

    Raises
    ------
    EstimationNotFoundError
        No such measurement or vehicle.
    EstimationInputError
        An unparsed measurement, a channel map that does not fit it, a bad payload or vehicle.
    """
    measurement = session.get(Measurement, measurement_id)
    if measurement is None:
        raise EstimationNotFoundError(f"no measurement {measurement_id}")
    if measurement.summary is None:
        raise EstimationInputError(
            f"measurement {measurement_id} was stored before uploads were parsed; upload it again"
        )
    try:
        parsing.effective_channel_map(measurement.summary, measurement.channel_map)
    except MeasurementError as exc:
        raise EstimationInputError(
            f"measurement {measurement_id}: {exc} (set its channel_map with PATCH "
            f"/measurements/{measurement_id})"
        ) from None
    if payload not in PAYLOADS:
        raise EstimationInputError(f"payload must be one of {', '.join(PAYLOADS)}")
    vehicle = _vehicle(session, vehicle_id, owner_id)
    job = Job(kind=JobKind.ESTIMATION.value, status=JobStatus.QUEUED.value, owner_id=owner_id)
    session.add(job)
    session.flush()
    row = Estimation(
        owner_id=owner_id,
        measurement_id=measurement_id,
        vehicle_id=vehicle_id,
        vehicle_snapshot=vehicle.to_dict(),
        payload=payload,
        smoother=smoother,
        time_varying=time_varying,
        job_id=job.id,
    )
    session.add(row)
    # Commit before sending: a worker that picks the task up must find its rows.
    session.commit()
    if enqueue:
        try:
            task_id = send_task(settings, TASK_ESTIMATION, row.id)
        except BROKER_ERRORS as exc:
            # Committed: the reaper sends it once the broker is back. The caller gets a
            # queued estimation, not an error.
            log.warning("estimation %s: broker unavailable (%s); the reaper will send", row.id, exc)
        else:
            _record_sent(session, job.id, task_id)
    return row


def _record_sent(session: Session, job_id: int, task_id: str) -> None:
    # A transaction that *starts* with its write: on SQLite it waits for the lock, where one
    # that read first would fail at once if a worker (already running the task) wrote since.
    for attempt in range(30):
        try:
            session.execute(
                update(Job)
                .where(Job.id == job_id)
                .values(sent_at=utcnow(), celery_task_id=task_id)
                .execution_options(synchronize_session=False)
            )
            session.commit()
            return
        except OperationalError:
            session.rollback()
            if attempt == 29:
                raise
            time.sleep(min(0.5, 0.02 * 2**attempt))


def cancel_estimation(session: Session, estimation_id: int) -> Estimation:
    """Ask an estimation to stop (checked between the estimation's stages).

    Raises
    ------
    EstimationNotFoundError
    EstimationStateError
        It has already finished.
    """
    row = get_estimation(session, estimation_id)
    job = session.get(Job, row.job_id) if row.job_id is not None else None
    if job is None:
        raise EstimationStateError(f"estimation {estimation_id} has no job")
    try:
        jobs.request_cancel(session, job)
    except jobs.JobStateError as exc:
        raise EstimationStateError(f"estimation {estimation_id}: {exc}") from None
    session.commit()
    session.refresh(job)
    return row


# -- status -------------------------------------------------------------------------------------
def describe(row: Estimation, job: Job | None) -> dict[str, Any]:
    """Return what the API shows of an estimation: inputs, job status and the result."""
    status = job.status if job is not None else JobStatus.FAILED.value
    result = row.result or {}
    return {
        "id": row.id,
        "owner_id": row.owner_id,
        "measurement_id": row.measurement_id,
        "vehicle_id": row.vehicle_id,
        "vehicle": row.vehicle_snapshot,
        "payload": row.payload,
        "smoother": row.smoother,
        "time_varying": row.time_varying,
        "job_id": row.job_id,
        "status": status,
        "progress": 1.0 if status == JobStatus.SUCCEEDED.value else (job.progress if job else 0.0),
        "attempts": job.attempts if job else 0,
        "error": job.error if job else "its job is gone",
        "cancel_requested": job.cancel_requested if job else False,
        "created_at": row.created_at,
        "started_at": job.started_at if job else None,
        "heartbeat_at": job.heartbeat_at if job else None,
        "finished_at": job.finished_at if job else None,
        "s0_m3": row.s0_m3,
        "theta": row.theta,
        "mean_speed_kmh": row.mean_speed_kmh,
        "iri_m_per_km": result.get("iri_m_per_km"),
        "iso_class": result.get("iso_class"),
        "length_m": result.get("length_m"),
        "sections": result.get("sections"),
        "result": result or None,
        "accepted": row.accepted_at is not None,
        "accepted_at": row.accepted_at,
        "accepted_by": row.accepted_by,
        "region_id": row.region_id,
        "road_type": row.road_type,
    }


def status_of(session: Session, estimation_id: int) -> dict[str, Any]:
    """Return `describe` of estimation ``estimation_id``."""
    row = get_estimation(session, estimation_id)
    job = session.get(Job, row.job_id) if row.job_id is not None else None
    return describe(row, job)


def list_estimations(
    session: Session,
    *,
    limit: int,
    offset: int,
    owner_id: int | None = None,
    measurement_id: int | None = None,
    status: str | None = None,
    accepted: bool | None = None,
) -> tuple[list[dict[str, Any]], int]:
    """Return a page of estimations (newest first) matching the filters, and their number."""
    query = select(Estimation, Job).outerjoin(Job, Job.id == Estimation.job_id)
    if owner_id is not None:
        query = query.where(Estimation.owner_id == owner_id)
    if measurement_id is not None:
        query = query.where(Estimation.measurement_id == measurement_id)
    if status is not None:
        query = query.where(Job.status == status)
    if accepted is not None:
        query = query.where(
            Estimation.accepted_at.is_not(None) if accepted else Estimation.accepted_at.is_(None)
        )
    total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
    rows = session.execute(
        query.order_by(Estimation.created_at.desc(), Estimation.id.desc())
        .limit(limit)
        .offset(offset)
    )
    return [describe(row, job) for row, job in rows], total


def load_profile(settings: Settings, row: Estimation) -> tuple[npt.NDArray[np.float64], float]:
    """Return the estimated profile's heights (m) and spatial step (m).

    Raises
    ------
    EstimationStateError
        The estimation has not succeeded (no profile yet).
    """
    if row.profile_path is None:
        raise EstimationStateError(f"estimation {row.id} has no profile (it has not succeeded)")
    with np.load(settings.data_dir / row.profile_path) as npz:
        heights = np.asarray(npz["heights"], dtype=np.float64)
        step = float(npz["spatial_step_m"])
    return heights, step


# -- the worker body ----------------------------------------------------------------------------
@dataclass(frozen=True)
class _Inputs:
    job_id: int
    path: Path
    file_format: str
    read_options: dict[str, Any]
    channel_map: dict[str, Any] | None
    vehicle: dict[str, Any]
    payload: str
    smoother: bool
    time_varying: bool


def _start_attempt(
    session: Session,
    settings: Settings,
    estimation_id: int,
    *,
    delivery_id: str | None,
    stale_after_s: float,
) -> _Inputs | None:
    """Count an attempt and mark the job running; None when there is nothing to do.

    Nothing to do: the estimation or its job is gone or finished, another message's attempt is
    alive (a duplicate: the reaper re-sent a message that was only slow), the job was cancelled
    (then it is marked so) or its attempts are used up (then it fails).
    """
    row = session.get(Estimation, estimation_id)
    if row is None or row.job_id is None:
        log.warning("estimation %s does not exist; task dropped", estimation_id)
        return None
    job = session.scalar(select(Job).where(Job.id == row.job_id).with_for_update())
    if job is None or job.status in jobs.TERMINAL:
        return None
    if job.cancel_requested:
        jobs.mark_cancelled(session, job.id)
        return None
    now = utcnow()
    running_elsewhere = (
        row.attempt_started_at is not None
        and (delivery_id is None or row.attempt_delivery_id != delivery_id)
        and not jobs.is_stale(job.heartbeat_at, now, stale_after_s)
    )
    if running_elsewhere:
        log.info(
            "estimation %s: attempt of message %s is alive; duplicate %s dropped",
            estimation_id,
            row.attempt_delivery_id,
            delivery_id,
        )
        return None
    if job.attempts >= job.max_attempts:
        jobs.mark_failed(session, job.id, _exhausted(job.attempts))
        return None
    measurement = (
        session.get(Measurement, row.measurement_id) if row.measurement_id is not None else None
    )
    if measurement is None:
        jobs.mark_failed(session, job.id, "its measurement was deleted")
        return None
    row.attempt_delivery_id = delivery_id
    row.attempt_started_at = now
    jobs.mark_running(session, job.id, attempts=job.attempts + 1)
    jobs.heartbeat(session, job.id, progress=0.0)
    return _Inputs(
        job_id=job.id,
        path=settings.data_dir / measurement.stored_path,
        file_format=measurement.format,
        read_options=dict(measurement.read_options or {}),
        channel_map=measurement.channel_map,
        vehicle=dict(row.vehicle_snapshot),
        payload=row.payload,
        smoother=row.smoother,
        time_varying=row.time_varying,
    )


def _exhausted(attempts: int) -> str:
    return (
        f"the estimation did not finish in {attempts} attempts: its worker process died or "
        "exceeded the time limit each time"
    )


class _Reporter:
    """Heartbeat and progress of a running estimation, from a thread; cancel checks."""

    def __init__(self, session_factory: SessionFactory, job_id: int, interval_s: float) -> None:
        self.session_factory = session_factory
        self.job_id = job_id
        self.interval_s = interval_s
        self.fraction = 0.0
        self._cancel = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=f"heartbeat-{job_id}", daemon=True)

    def beat(self) -> None:
        fraction = self.fraction

        def work(session: Session) -> bool:
            # The write first: a SQLite transaction that starts by writing waits for the lock.
            jobs.heartbeat(session, self.job_id, progress=fraction)
            flag = session.scalar(select(Job.cancel_requested).where(Job.id == self.job_id))
            return bool(flag)

        self._cancel = _transaction(self.session_factory, work)

    def _loop(self) -> None:
        # The filter stage has no callbacks of its own; the beat must go on while it runs.
        while not self._stop.wait(self.interval_s):
            try:
                self.beat()
            except Exception:  # a missed beat is harmless; a dead thread would not be
                log.exception("heartbeat of job %s failed", self.job_id)

    def progress(self, fraction: float, stage: str) -> None:
        """Record progress, and stop when cancelled (the `roadload.estimate_road` callback)."""
        self.fraction = min(1.0, max(0.0, fraction))
        if self._cancel:
            raise _Cancelled(stage)

    @contextmanager
    def running(self) -> Iterator[_Reporter]:
        self._thread.start()
        try:
            yield self
        finally:
            self._stop.set()
            self._thread.join()


def _write_profile(data_dir: Path, estimation_id: int, heights: Any, step: float) -> str:
    relative = f"{ESTIMATION_DIR}/{estimation_id}.npz"
    target = data_dir / relative
    target.parent.mkdir(parents=True, exist_ok=True)
    # Write then rename: a crash never leaves a truncated file under the final name, and a
    # second attempt racing the first replaces it with identical content.
    fd, tmp = tempfile.mkstemp(dir=target.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, heights=np.asarray(heights, dtype="<f8"), spatial_step_m=float(step))
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return relative


def run_estimation(
    session_factory: SessionFactory,
    settings: Settings,
    estimation_id: int,
    *,
    stale_after_s: float = DEFAULT_STALE_AFTER_S,
    delivery_id: str | None = None,
) -> None:
    """Estimate the road of one estimation's measurement and store it (the task body).

    Parameters
    ----------
    session_factory : sessionmaker
        Sessions of the application database.
    settings : Settings
        The data directory.
    estimation_id : int
        The estimation to run.
    stale_after_s : float
        The reaper's threshold; heartbeats are written several times within it.
    delivery_id : str, optional
        The Celery task id of the message being run (None: a call of its own).

    Notes
    -----
    Safe to call any number of times: a finished job makes it a no-op and a duplicate message
    is dropped while the first attempt is alive. No transaction is open while the file is
    read and the filter runs.
    """
    start = _transaction(
        session_factory,
        lambda s: _start_attempt(
            s, settings, estimation_id, delivery_id=delivery_id, stale_after_s=stale_after_s
        ),
    )
    if start is None:
        return
    crash_point("estimation.mid_run")
    reporter = _Reporter(session_factory, start.job_id, min(5.0, stale_after_s / 5))
    try:
        with reporter.running():
            measurement = parsing.read_file(start.path, start.file_format, start.read_options)
            cmap = ChannelMap.parse(start.channel_map) if start.channel_map is not None else None
            estimate = estimate_road(
                measurement,
                cmap,
                CoreVehicle.from_dict(start.vehicle),
                payload=start.payload,
                smoother=start.smoother,
                time_varying=start.time_varying,
                progress=reporter.progress,
            )
    except _Cancelled:
        _transaction(session_factory, lambda s: jobs.mark_cancelled(s, start.job_id))
        return
    except (MeasurementError, ObservabilityError, ValueError) as exc:
        # Deterministic (the file, the channels, the vehicle): another attempt cannot help.
        message = str(exc)
        _transaction(session_factory, lambda s: jobs.mark_failed(s, start.job_id, message))
        return
    except OSError as exc:
        # The stored file is unreadable: a server-side problem, said without the path.
        log.error("estimation %s: %s", estimation_id, exc)
        error = "the measurement's stored file cannot be read; tell an admin"
        _transaction(session_factory, lambda s: jobs.mark_failed(s, start.job_id, error))
        return
    relpath = _write_profile(
        settings.data_dir, estimation_id, estimate.heights, estimate.spatial_step_m
    )
    result = estimate.to_dict()
    theta = result["theta"]

    def finish(session: Session) -> None:
        if jobs.mark_succeeded(session, start.job_id):
            session.execute(
                update(Estimation)
                .where(Estimation.id == estimation_id)
                .values(
                    result=result,
                    s0_m3=float(estimate.s0_m3),
                    theta=None if theta is None else float(theta),
                    mean_speed_kmh=float(estimate.mean_speed_kmh),
                    profile_path=relpath,
                )
                .execution_options(synchronize_session=False)
            )

    _transaction(session_factory, finish)


def fail_estimation(session_factory: SessionFactory, estimation_id: int, error: str) -> None:
    """Fail an estimation's job with a readable ``error`` (no-op if it has finished)."""

    def work(session: Session) -> None:
        row = session.get(Estimation, estimation_id)
        if row is not None and row.job_id is not None:
            jobs.mark_failed(session, row.job_id, error)

    _transaction(session_factory, work)


# -- the reaper ---------------------------------------------------------------------------------
def _reap_one(
    session: Session, row: Estimation, job: Job, stale_after_s: float, queue_moving: bool
) -> tuple[bool, str | None]:
    """Decide about one active estimation: (send it now, terminal status moved to or None)."""
    now = utcnow()
    started = row.attempt_started_at is not None and (
        job.sent_at is None or row.attempt_started_at >= job.sent_at
    )
    if job.cancel_requested:
        if not started or jobs.is_stale(job.heartbeat_at, now, stale_after_s):
            jobs.mark_cancelled(session, job.id)
            return False, JobStatus.CANCELLED.value
        return False, None
    if job.sent_at is None and row.attempt_started_at is None:
        if (now - job.created_at).total_seconds() < min(stale_after_s, NEVER_SENT_GRACE_S):
            return False, None  # its creator is probably sending it right now
    elif started:
        if not jobs.is_stale(job.heartbeat_at, now, stale_after_s):
            return False, None  # alive as long as it beats
    elif queue_moving or not jobs.is_stale(job.sent_at, now, stale_after_s):
        # Sent and not started: waiting behind other tasks while the workers are busy; lost
        # only if they idle past the threshold.
        return False, None
    if job.attempts >= job.max_attempts:
        jobs.mark_failed(session, job.id, _exhausted(job.attempts))
        return False, JobStatus.FAILED.value
    # Claimed by a conditional update: of several reapers that judged it from the same
    # sent_at, one sends it.
    claimed = session.execute(
        update(Job)
        .where(
            Job.id == job.id,
            Job.sent_at.is_(None) if job.sent_at is None else Job.sent_at == job.sent_at,
        )
        .values(sent_at=now)
        .execution_options(synchronize_session=False)
    )
    return bool(getattr(claimed, "rowcount", 0)), None


def reap(
    session_factory: SessionFactory, settings: Settings, *, stale_after_s: float
) -> dict[str, int]:
    """Reconcile the active estimation jobs with reality (ARCHITECTURE.md, Jobs).

    An estimation never sent is sent; one whose attempt's heartbeat (or, sent and never
    started, whose send) is older than ``stale_after_s`` is sent again while the workers idle;
    one whose attempts reached the limit fails with a readable error; one with a cancel
    request and no live attempt is marked cancelled. Campaign jobs are not looked at.

    Returns
    -------
    dict
        Counts: ``estimations`` examined, ``estimations_sent``, ``estimations_failed``,
        ``estimations_cancelled``.
    """
    report = {
        "estimations": 0,
        "estimations_sent": 0,
        "estimations_failed": 0,
        "estimations_cancelled": 0,
    }
    with session_factory() as session:
        last_beat = session.scalar(
            select(func.max(Job.heartbeat_at)).where(Job.status.in_(jobs.ACTIVE))
        )
        ids = list(
            session.scalars(
                select(Estimation.id)
                .join(Job, Job.id == Estimation.job_id)
                .where(Job.kind == JobKind.ESTIMATION.value, Job.status.in_(jobs.ACTIVE))
                .order_by(Estimation.id)
            )
        )
    queue_moving = not jobs.is_stale(last_beat, utcnow(), stale_after_s)
    for estimation_id in ids:

        def work(session: Session, estimation_id: int = estimation_id) -> tuple[bool, str | None]:
            row = session.get(Estimation, estimation_id)
            job = session.get(Job, row.job_id) if row and row.job_id else None
            if row is None or job is None or job.status in jobs.TERMINAL:
                return False, None
            return _reap_one(session, row, job, stale_after_s, queue_moving)

        try:
            send, outcome = _transaction(session_factory, work)
        except Exception:  # one broken estimation must not stop the reaper for the others
            log.exception("reaper: estimation %s", estimation_id)
            continue
        report["estimations"] += 1
        if outcome is not None:
            report[f"estimations_{outcome}"] += 1
        if send:
            try:
                task_id = send_task(settings, TASK_ESTIMATION, estimation_id)
            except BROKER_ERRORS as exc:
                # Claimed but not sent: stale after stale_after_s, so a later run sends it.
                log.warning("reaper: broker unavailable (%s)", exc)
                return report
            _record_task_id(session_factory, estimation_id, task_id)
            report["estimations_sent"] += 1
    if any(report[k] for k in report if k != "estimations"):
        log.info("reaper: %s", report)
    return report


def _record_task_id(session_factory: SessionFactory, estimation_id: int, task_id: str) -> None:
    def work(session: Session) -> None:
        job_id = select(Estimation.job_id).where(Estimation.id == estimation_id).scalar_subquery()
        session.execute(
            update(Job)
            .where(Job.id == job_id)
            .values(celery_task_id=task_id)
            .execution_options(synchronize_session=False)
        )

    _transaction(session_factory, work)


# -- acceptance and dataset versions ------------------------------------------------------------
def accept_estimation(session: Session, row: Estimation, *, actor_id: int) -> Estimation:
    """Make a succeeded estimation evidence for its measurement's region and road type.

    Raises
    ------
    EstimationStateError
        Not succeeded, or already accepted (also when a concurrent accept won).
    EstimationInputError
        Its measurement is gone or has no region or road type.
    """
    job = session.get(Job, row.job_id) if row.job_id is not None else None
    if job is None or job.status != JobStatus.SUCCEEDED.value:
        status = job.status if job is not None else "no job"
        raise EstimationStateError(
            f"estimation {row.id} has not succeeded ({status}); only a succeeded one is accepted"
        )
    if row.accepted_at is not None:
        raise EstimationStateError(f"estimation {row.id} is already accepted")
    measurement = (
        session.get(Measurement, row.measurement_id) if row.measurement_id is not None else None
    )
    if measurement is None:
        raise EstimationInputError(f"estimation {row.id}: its measurement was deleted")
    if measurement.region_id is None or measurement.road_type is None:
        raise EstimationInputError(
            f"measurement {measurement.id} has no region or road type; set them with PATCH "
            f"/measurements/{measurement.id} first"
        )
    now = utcnow()
    # Conditional: of two concurrent accepts, one changes the row and the other gets a 409.
    result = session.execute(
        update(Estimation)
        .where(Estimation.id == row.id, Estimation.accepted_at.is_(None))
        .values(
            accepted_at=now,
            accepted_by=actor_id,
            region_id=measurement.region_id,
            road_type=measurement.road_type,
        )
        .execution_options(synchronize_session=False)
    )
    if not getattr(result, "rowcount", 0):
        session.rollback()
        raise EstimationStateError(f"estimation {row.id} is already accepted")
    record(
        session,
        actor_id,
        "estimation.accept",
        "estimation",
        row.id,
        measurement_id=measurement.id,
        region_id=measurement.region_id,
        road_type=measurement.road_type,
        s0_m3=row.s0_m3,
        theta=row.theta,
        mean_speed_kmh=row.mean_speed_kmh,
    )
    session.commit()
    session.refresh(row)
    return row


def _mean_std(values: list[float]) -> tuple[float, float]:
    # The sample standard deviation (n − 1), as the paper's tables give; one value has none
    # to give, and 0 is what a dataset with a single recording honestly knows.
    array = np.asarray(values, dtype=np.float64)
    std = float(np.std(array, ddof=1)) if array.size > 1 else 0.0
    return float(np.mean(array)), std


def evidence_statistics(rows: list[Estimation]) -> dict[str, dict[str, Any]]:
    """Return per road type the S0, θ and speed mean and std of accepted estimations.

    Parameters
    ----------
    rows : list of Estimation
        Accepted estimations (with ``road_type``, ``s0_m3``, ``theta``, ``mean_speed_kmh``).

    Returns
    -------
    dict
        Road type → ``{"S0_mean", "S0_std", "theta_mean", "theta_std", "speed_mean",
        "speed_std", "estimation_ids", "theta_from"}`` in the reference_campaign.json units
        (S0 m³, speed km/h). θ uses only the estimations whose θ is finite (``theta_from``
        counts them); a road type none of whose estimations has a finite θ is left out.
    """
    by_type: dict[str, list[Estimation]] = {}
    for row in rows:
        if row.road_type is not None and row.s0_m3 is not None:
            by_type.setdefault(row.road_type, []).append(row)
    out: dict[str, dict[str, Any]] = {}
    for road, group in by_type.items():
        thetas = [float(r.theta) for r in group if r.theta is not None and math.isfinite(r.theta)]
        if not thetas:
            continue
        s0_mean, s0_std = _mean_std([float(r.s0_m3 or 0.0) for r in group])
        theta_mean, theta_std = _mean_std(thetas)
        speed_mean, speed_std = _mean_std([float(r.mean_speed_kmh or 0.0) for r in group])
        out[road] = {
            "S0_mean": s0_mean,
            "S0_std": s0_std,
            "theta_mean": theta_mean,
            "theta_std": theta_std,
            "speed_mean": speed_mean,
            "speed_std": speed_std,
            "estimation_ids": sorted(r.id for r in group),
            "theta_from": len(thetas),
        }
    return out


def version_from_estimations(
    session: Session,
    settings: Settings,
    region: Region,
    *,
    actor_id: int,
    reason: str,
) -> tuple[DatasetVersion, dict[str, dict[str, Any]]]:
    """Build the region's next dataset version from its accepted estimations, and commit.

    The road types with accepted evidence get their S0, θ and speed mean and std from it; the
    other road types, the usage table, the surveyed customers and the survey rows are carried
    over from the latest version. The accepted estimations' ids are the version's provenance
    (its ``source``) and are listed in the audit entry.

    Returns
    -------
    DatasetVersion, dict
        The new version, and the statistics used per road type (`evidence_statistics`).

    Raises
    ------
    EstimationInputError
        Nothing accepted for the region (or nothing with a finite θ), no version to carry the
        rest over from, or a resulting dataset the core refuses.
    roadload_service.datasets.service.VersionConflictError
        A concurrent writer took the version number; retry.
    """
    rows = list(
        session.scalars(
            select(Estimation)
            .where(Estimation.region_id == region.id, Estimation.accepted_at.is_not(None))
            .order_by(Estimation.id)
        )
    )
    if not rows:
        raise EstimationInputError(f"region {region.name!r} has no accepted estimation")
    stats = evidence_statistics(rows)
    if not stats:
        raise EstimationInputError(
            f"region {region.name!r}: no accepted estimation has a finite θ (no section "
            "variance modulation was found), so no road type can be updated"
        )
    try:
        latest = catalog.latest_version(session, region.id)
    except LookupError as exc:
        raise EstimationInputError(str(exc)) from None
    document = catalog.full_document(latest, settings.data_dir)
    for road, values in stats.items():
        document["road_types"][road] = {
            key: values[key]
            for key in ("S0_mean", "S0_std", "theta_mean", "theta_std", "speed_mean", "speed_std")
        }
    ids = sorted(i for values in stats.values() for i in values["estimation_ids"])
    per_type = "; ".join(
        f"{road}: {', '.join(str(i) for i in stats[road]['estimation_ids'])}"
        for road in ROAD_TYPES
        if road in stats
    )
    source = (
        f"roadload road estimation: accepted estimations {per_type}; other road types, usage "
        f"and survey carried over from version {latest.number}"
    )
    try:
        version = create_dataset_version(
            session,
            region.name,
            document,
            author_id=actor_id,
            reason=reason,
            data_dir=settings.data_dir,
            source=source,
        )
    except ValueError as exc:  # roadload.DatasetError included
        session.rollback()
        raise EstimationInputError(f"region {region.name!r}: {exc}") from None
    record(
        session,
        actor_id,
        "dataset_version.from_estimations",
        "dataset_version",
        version.id,
        region=region.name,
        number=version.number,
        parent_number=latest.number,
        estimation_ids=ids,
        road_types=sorted(stats),
        reason=reason,
    )
    session.commit()
    return version, stats


def estimation_counts(stats: Mapping[str, Mapping[str, Any]]) -> dict[str, int]:
    """Return the number of accepted estimations behind each updated road type."""
    return {road: len(values["estimation_ids"]) for road, values in stats.items()}
