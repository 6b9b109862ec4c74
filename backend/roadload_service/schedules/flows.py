"""The worker body of a schedule: simulate its events and match the campaign's target.

The job protocol is `roadload_service.jobs`': the attempt is counted in a step of its own
(`start`), the inputs are read afterwards (a failing read is recorded and fails the schedule at
the attempt limit), one `Reporter` beats from a thread while `roadload.plan_schedule` runs and
takes its progress after every event (a cancel is noticed there), and schedule.json is written
durably before `roadload_service.jobs.flow.finish` commits its path with the job's success. A
schedule the core refuses (`roadload.ScheduleError`, `roadload.EventError`) fails at once with
the core's one-line message: another attempt would give the same answer.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from typing import Any, Literal, cast

from sqlalchemy import update
from sqlalchemy.orm import Session, sessionmaker

from roadload import (
    DEFAULT_SLOPES,
    CampaignResult,
    EventError,
    EventRoad,
    EventSpec,
    ResultError,
    ScheduleError,
    plan_schedule,
)
from roadload_service.campaigns.models import Campaign
from roadload_service.db import run_transaction
from roadload_service.estimations.models import Estimation
from roadload_service.estimations.service import load_profile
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
from roadload_service.metrics import timed_unit
from roadload_service.schedules.models import Schedule
from roadload_service.schedules.scheduled import KIND, UNIT
from roadload_service.schedules.service import ScheduleStateError
from roadload_service.schedules.storage import schedule_relpath
from roadload_service.settings import Settings

SessionFactory = sessionmaker[Session]
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class _Inputs:
    result: CampaignResult
    campaign_id: int
    events: list[EventSpec]
    roads: dict[str, EventRoad]
    target: Literal["customer", "envelope"]
    quantile: float | None
    slopes: tuple[float, ...]
    weights: dict[str, float] | None


def start(
    session_factory: SessionFactory,
    schedule_id: int,
    *,
    delivery_id: str | None,
    stale_after_s: float,
) -> Attempt | None:
    """Count an attempt of the schedule (`roadload_service.jobs.units.start_subject_unit`).

    None when there is nothing to do: the schedule or its job is gone or finished, another
    message's attempt is alive (a duplicate), the job was cancelled (then it is marked so) or
    its attempts are used up (then it fails).
    """
    return start_subject_unit(
        session_factory,
        Schedule,
        schedule_id,
        delivery_id=delivery_id,
        stale_after_s=stale_after_s,
        noun="schedule",
        kind=KIND.name,
        unit_name=UNIT,
    )


def _estimation_road(session: Session, settings: Settings, name: str, road: str) -> EventRoad:
    """Return the profile of the accepted estimation ``road`` names (``estimation:<id>``)."""
    estimation_id = int(road.split(":", 1)[1])
    row = session.get(Estimation, estimation_id)
    if row is None or row.accepted_at is None:
        # Deleted or unaccepted since the request was checked: the event's road is gone.
        raise EventError(f"event {name}: estimation {estimation_id} is no longer accepted")
    heights, step = load_profile(settings, row)
    return EventRoad(heights, step, f"accepted estimation {estimation_id}")


def _read_inputs(session: Session, settings: Settings, schedule_id: int) -> _Inputs:
    """Read a schedule's inputs: the campaign's result and the events' specs and roads.

    Raises
    ------
    ScheduleStateError
        The schedule or its campaign is gone, or the campaign's result file is damaged.
    OSError
        The result file cannot be read (the attempt limit applies).
    EventError
        An estimation an event names is no longer accepted.
    """
    schedule = session.get(Schedule, schedule_id)
    if schedule is None:
        raise ScheduleStateError(f"schedule {schedule_id} is gone")
    campaign = (
        session.get(Campaign, schedule.campaign_id) if schedule.campaign_id is not None else None
    )
    if campaign is None:
        raise ScheduleStateError("its campaign was deleted")
    specs: list[EventSpec] = []
    roads: dict[str, EventRoad] = {}
    for event in schedule.events:
        name, road = str(event["name"]), str(event["road"])
        specs.append(
            EventSpec(
                name=name,
                road=road,
                speed_kmh=float(event["speed_kmh"]),
                payload=str(event["payload"]),
                lap_km=None if event.get("lap_km") is None else float(event["lap_km"]),
            )
        )
        if road.startswith("estimation:"):
            roads[name] = _estimation_road(session, settings, name, road)
    slopes = DEFAULT_SLOPES if schedule.slopes is None else tuple(schedule.slopes)
    if campaign.result_path is None:
        raise ScheduleStateError(f"its campaign {campaign.id} has no result")
    path = settings.data_dir / campaign.result_path
    try:
        # As ``roadload schedule --result`` reads it: the spectra sidecar mapped beside it.
        result = CampaignResult.load(path)
    except ResultError as exc:
        # The core names files by their full path: the user sees names only.
        raise ScheduleStateError(
            f"its campaign's result is damaged ({str(exc).replace(str(path.parent) + '/', '')})"
        ) from None
    return _Inputs(
        result=result,
        campaign_id=campaign.id,
        events=specs,
        roads=roads,
        target=cast(Literal["customer", "envelope"], schedule.target),
        quantile=schedule.quantile,
        slopes=tuple(float(b) for b in slopes),
        weights=None if schedule.weights is None else dict(schedule.weights),
    )


def _fail(session_factory: SessionFactory, job_id: int, error: str) -> None:
    run_transaction(session_factory, lambda s: jobs.mark_failed(s, job_id, error))


def run_schedule(
    session_factory: SessionFactory,
    settings: Settings,
    schedule_id: int,
    *,
    delivery_id: str | None = None,
    stale_after_s: float = DEFAULT_STALE_AFTER_S,
) -> None:
    """Derive a schedule and store its schedule.json (the task body).

    Parameters
    ----------
    session_factory : sessionmaker
        The application database.
    settings : Settings
        Where the campaign results, the estimated profiles and the schedules are.
    schedule_id : int
        The schedule to run.
    delivery_id : str, optional
        This message's Celery task id; None when called directly (then a message of its own).
    stale_after_s : float
        The reaper's threshold, for the beats and the duplicate check.

    Notes
    -----
    Safe to call any number of times: a finished job makes it a no-op, a duplicate message is
    dropped while the first attempt is alive, and two racing attempts write identical files
    (the schedule depends on its stored inputs only). No transaction is open while the events
    are simulated.
    """
    attempt = start(
        session_factory, schedule_id, delivery_id=delivery_id, stale_after_s=stale_after_s
    )
    if attempt is None:
        return
    crash_point("schedule.mid_run")
    try:
        with session_factory() as session:
            inputs = _read_inputs(session, settings, schedule_id)
    except (ScheduleStateError, EventError) as exc:
        # A deleted campaign or estimation does not come back: fail now with the reason.
        _fail(session_factory, attempt.job_id, str(exc))
        return
    except Exception as exc:  # counted already: recorded, and the attempt limit applies
        attempt_failed(session_factory, JobUnit, attempt, f"its inputs cannot be read ({exc})")
        return
    reporter = Reporter(
        session_factory, JobUnit, attempt, beat_interval(stale_after_s), job_progress=True
    )
    try:
        with timed_unit(KIND.name, UNIT), reporter.beating():
            planned = plan_schedule(
                inputs.result,
                inputs.events,
                quantile=inputs.quantile,
                target=inputs.target,
                slopes=inputs.slopes,
                weights=inputs.weights,
                roads=inputs.roads,
                provenance={"campaign_id": inputs.campaign_id, "schedule_id": schedule_id},
                # The fraction as the job's progress, and a cancel noticed between events.
                progress=lambda fraction: reporter.check(fraction, "schedule"),
            )
            doc: dict[str, Any] = planned.to_dict()
    except Cancelled:
        run_transaction(session_factory, lambda s: jobs.mark_cancelled(s, attempt.job_id))
        return
    except (ScheduleError, EventError, ValueError) as exc:
        # Deterministic (a road too short, a quantity no event damages): another attempt
        # cannot help, so the job fails now with the core's reason.
        _fail(session_factory, attempt.job_id, str(exc))
        return
    content = json.dumps(doc, indent=1, allow_nan=False).encode("utf-8")
    relpath = schedule_relpath(schedule_id)
    write_durably(settings.data_dir / relpath, lambda fh: fh.write(content))

    def store(session: Session) -> None:
        session.execute(
            update(Schedule)
            .where(Schedule.id == schedule_id)
            .values(result_path=relpath)
            .execution_options(synchronize_session=False)
        )

    finish(session_factory, settings, KIND, attempt, store)


def fail_schedule(session_factory: SessionFactory, schedule_id: int, error: str) -> None:
    """Fail a schedule's job with a readable ``error`` (no-op if it has finished)."""
    run_transaction(session_factory, lambda s: jobs.mark_failed_of(s, Schedule, schedule_id, error))
