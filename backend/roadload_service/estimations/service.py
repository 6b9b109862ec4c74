"""Road estimations: creation, lookups and status (a job kind of one unit).

1. `create_estimation` checks the measurement (parsed, its channel map fitting the file), the
   vehicle and the options, commits a queued `Job` with its `Estimation` and its one unit of
   work (`roadload_service.jobs.models.JobUnit`), *then* sends the task by name and records
   ``sent_at``. A crash between the commit and the send leaves ``sent_at`` NULL, which the
   reaper repairs.
2. `roadload_service.estimations.flows.run_estimation` is the worker body, and
   `roadload_service.estimations.scheduled` the kind's declaration for the reaper.
3. Acceptance as evidence and dataset versions built from it live in
   `roadload_service.estimations.evidence` (which imports this module, not the reverse).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import numpy.typing as npt
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

# Every table, so foreign keys to users, vehicles, regions resolve in a worker process.
import roadload_service.models  # noqa: F401
from roadload import (
    PAYLOADS,
    MeasurementError,
)
from roadload_service.estimations.models import Estimation
from roadload_service.estimations.scheduled import KIND, UNIT
from roadload_service.jobs import service as jobs
from roadload_service.jobs.flow import add_units, send_new
from roadload_service.jobs.models import Job, JobKind, JobStatus
from roadload_service.measurements import parsing
from roadload_service.measurements.models import Measurement
from roadload_service.queries import count_of, where_given
from roadload_service.settings import Settings
from roadload_service.vehicles.service import core_vehicle

SessionFactory = sessionmaker[Session]
log = logging.getLogger(__name__)

# The job protocol's errors, under the names this kind's callers use: the request cannot be
# estimated (measurement, channel map, vehicle, options: 422); no estimation, or no
# measurement, vehicle or region it names (404); not in a state that allows it (409).
EstimationInputError = jobs.JobInputError
EstimationNotFoundError = jobs.JobNotFoundError
EstimationStateError = jobs.JobStateError


# -- creation -----------------------------------------------------------------------------------
def get_estimation(session: Session, estimation_id: int) -> Estimation:
    """Return estimation ``estimation_id``; `EstimationNotFoundError` if missing."""
    return jobs.get_subject(session, Estimation, estimation_id, "estimation")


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
    calibrate: bool = False,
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
    smoother, time_varying, calibrate : bool
        `roadload.estimate_road` options (``calibrate``: the vehicle from the recording).
    enqueue : bool
        False: commit without sending (``sent_at`` NULL), the state a crash between commit and
        send leaves; the reaper sends it later. For tests.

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
            f"measurement {measurement_id}: {exc} (set its channel map on the recording's page "
            "first)",
            field="channel_map",
        ) from None
    if payload not in PAYLOADS:
        raise EstimationInputError(f"payload must be one of {', '.join(PAYLOADS)}")
    vehicle = core_vehicle(
        session,
        vehicle_id,
        owner_id,
        missing=EstimationNotFoundError,
        invalid=EstimationInputError,
    )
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
        calibrate=calibrate,
        job_id=job.id,
    )
    session.add(row)
    # The one unit of work, its task id chosen before the send (the reaper's probe).
    add_units(session, KIND, job, [(UNIT, 0)])
    # Commit before sending: a worker that picks the task up must find its rows.
    session.commit()
    if enqueue:
        # On a broker error the caller gets a queued estimation; the reaper sends it later.
        send_new(session, settings, KIND, job.id)
        session.refresh(row)  # loaded again, should a retried record have expired it
    return row


def cancel_estimation(session: Session, estimation_id: int) -> Estimation:
    """Ask an estimation to stop (checked between the estimation's stages).

    Raises
    ------
    EstimationNotFoundError
    EstimationStateError
        It has already finished.
    """
    row = get_estimation(session, estimation_id)
    jobs.cancel(session, row.job_id, f"estimation {estimation_id}", EstimationStateError)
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
        "calibrate": row.calibrate,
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
        "calibration": result.get("calibration"),
        "innovation_whiteness": result.get("innovation_whiteness"),
        "theta_uncorrected": result.get("theta_uncorrected"),
        "result": result or None,
        "accepted": row.accepted_at is not None,
        "accepted_at": row.accepted_at,
        "accepted_by": row.accepted_by,
        "accepted_by_name": row.accepted_by_name,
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
    query = where_given(
        select(Estimation, Job).outerjoin(Job, Job.id == Estimation.job_id),
        (Estimation.owner_id, owner_id),
        (Estimation.measurement_id, measurement_id),
        (Job.status, status),
    )
    if accepted is not None:
        query = query.where(
            Estimation.accepted_at.is_not(None) if accepted else Estimation.accepted_at.is_(None)
        )
    total = count_of(session, query)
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
