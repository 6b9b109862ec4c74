"""The worker body of an estimation: read the recording, run the filter, store the road.

The job protocol is `roadload_service.jobs`': the attempt is counted in a step of its own
(`start`), the inputs are read afterwards, one `Reporter` beats from a thread while the filter
runs (it has no callbacks of its own between stages) and checks the cancel flag at each stage,
and the profile is written durably before `roadload_service.jobs.flow.finish` commits the
result with the job's success. A bad file or channel set fails the job at once with the core's
one-line message: another attempt would give the same answer.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import update
from sqlalchemy.orm import Session, sessionmaker

from roadload import (
    CalibrationError,
    ChannelMap,
    MeasurementError,
    ObservabilityError,
    estimate_road,
)
from roadload import Vehicle as CoreVehicle
from roadload_service.db import run_transaction
from roadload_service.estimations.models import Estimation
from roadload_service.estimations.scheduled import KIND, UNIT
from roadload_service.faults import crash_point
from roadload_service.jobs import service as jobs
from roadload_service.jobs.files import write_durably
from roadload_service.jobs.flow import finish
from roadload_service.jobs.models import JobUnit
from roadload_service.jobs.reporter import Cancelled, Reporter, beat_interval
from roadload_service.jobs.units import (
    DEFAULT_STALE_AFTER_S,
    Attempt,
    attempt_failed,
    start_subject_unit,
)
from roadload_service.measurements import parsing
from roadload_service.measurements.models import Measurement
from roadload_service.metrics import timed_unit
from roadload_service.settings import Settings

SessionFactory = sessionmaker[Session]
log = logging.getLogger(__name__)

ESTIMATION_DIR = "estimations"
"""Sub-directory of the data directory holding the estimated profiles, one ``.npz`` each."""


@dataclass(frozen=True)
class _Inputs:
    path: Path
    file_format: str
    read_options: dict[str, Any]
    channel_map: dict[str, Any] | None
    vehicle: dict[str, Any]
    payload: str
    smoother: bool
    time_varying: bool
    calibrate: bool


def start(
    session_factory: SessionFactory,
    estimation_id: int,
    *,
    delivery_id: str | None,
    stale_after_s: float,
) -> Attempt | None:
    """Count an attempt of the estimation (`roadload_service.jobs.units.start_subject_unit`).

    None when there is nothing to do: the estimation or its job is gone or finished, another
    message's attempt is alive (a duplicate), the job was cancelled (then it is marked so) or
    its attempts are used up (then it fails).
    """
    return start_subject_unit(
        session_factory,
        Estimation,
        estimation_id,
        delivery_id=delivery_id,
        stale_after_s=stale_after_s,
        noun="estimation",
        kind=KIND.name,
        unit_name=UNIT,
    )


def _read_inputs(session: Session, settings: Settings, estimation_id: int) -> _Inputs | None:
    row = session.get(Estimation, estimation_id)
    if row is None:
        return None
    measurement = (
        session.get(Measurement, row.measurement_id) if row.measurement_id is not None else None
    )
    if measurement is None:
        return None
    return _Inputs(
        path=settings.data_dir / measurement.stored_path,
        file_format=measurement.format,
        read_options=dict(measurement.read_options or {}),
        channel_map=measurement.channel_map,
        vehicle=dict(row.vehicle_snapshot),
        payload=row.payload,
        smoother=row.smoother,
        time_varying=row.time_varying,
        calibrate=row.calibrate,
    )


def _write_profile(data_dir: Path, estimation_id: int, heights: Any, step: float) -> str:
    relative = f"{ESTIMATION_DIR}/{estimation_id}.npz"
    # A second attempt racing the first replaces the file with identical content.
    write_durably(
        data_dir / relative,
        lambda fh: np.savez(fh, heights=np.asarray(heights, dtype="<f8"), spatial_step_m=step),
    )
    return relative


def _fail(session_factory: SessionFactory, job_id: int, error: str) -> None:
    run_transaction(session_factory, lambda s: jobs.mark_failed(s, job_id, error))


def run_estimation(
    session_factory: SessionFactory,
    settings: Settings,
    estimation_id: int,
    *,
    delivery_id: str | None = None,
    stale_after_s: float = DEFAULT_STALE_AFTER_S,
) -> None:
    """Estimate the road of one estimation's measurement and store it (the task body).

    Parameters
    ----------
    session_factory : sessionmaker
        The application database.
    settings : Settings
        Where the recordings and profiles are.
    estimation_id : int
        The estimation to run.
    delivery_id : str, optional
        This message's Celery task id; None when called directly (then a message of its own).
    stale_after_s : float
        The reaper's threshold, for the beats (five within it) and the duplicate check.

    Notes
    -----
    Safe to call any number of times: a finished job makes it a no-op and a duplicate message
    is dropped while the first attempt is alive. No transaction is open while the file is
    read and the filter runs.
    """
    attempt = start(
        session_factory, estimation_id, delivery_id=delivery_id, stale_after_s=stale_after_s
    )
    if attempt is None:
        return
    crash_point("estimation.mid_run")
    try:
        with session_factory() as session:
            inputs = _read_inputs(session, settings, estimation_id)
    except Exception as exc:  # counted already: recorded, and the attempt limit applies
        attempt_failed(session_factory, JobUnit, attempt, f"its inputs cannot be read ({exc})")
        return
    if inputs is None:
        _fail(session_factory, attempt.job_id, "its measurement was deleted")
        return
    reporter = Reporter(
        session_factory, JobUnit, attempt, beat_interval(stale_after_s), job_progress=True
    )
    try:
        with timed_unit(KIND.name, UNIT), reporter.beating():
            measurement = parsing.read_file(inputs.path, inputs.file_format, inputs.read_options)
            cmap = ChannelMap.parse(inputs.channel_map) if inputs.channel_map is not None else None
            estimate = estimate_road(
                measurement,
                cmap,
                CoreVehicle.from_dict(inputs.vehicle),
                payload=inputs.payload,
                smoother=inputs.smoother,
                time_varying=inputs.time_varying,
                calibrate=inputs.calibrate,
                progress=reporter.check,
            )
    except Cancelled:
        run_transaction(session_factory, lambda s: jobs.mark_cancelled(s, attempt.job_id))
        return
    except (MeasurementError, ObservabilityError, CalibrationError, ValueError) as exc:
        # Deterministic (the file, the channels, the vehicle, a recording that cannot support
        # a calibration): another attempt cannot help, so the job fails now with the reason.
        _fail(session_factory, attempt.job_id, str(exc))
        return
    except OSError as exc:
        # The stored file is unreadable: a server-side problem, said without the path.
        log.error("estimation %s: %s", estimation_id, exc)
        error = "the measurement's stored file cannot be read; tell an admin"
        _fail(session_factory, attempt.job_id, error)
        return
    relpath = _write_profile(
        settings.data_dir, estimation_id, estimate.heights, float(estimate.spatial_step_m)
    )
    result = estimate.to_dict()
    theta = result["theta"]

    def store(session: Session) -> None:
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

    finish(session_factory, settings, KIND, attempt, store)


def fail_estimation(session_factory: SessionFactory, estimation_id: int, error: str) -> None:
    """Fail an estimation's job with a readable ``error`` (no-op if it has finished)."""
    run_transaction(
        session_factory, lambda s: jobs.mark_failed_of(s, Estimation, estimation_id, error)
    )
