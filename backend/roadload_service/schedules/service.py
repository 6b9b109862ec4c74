"""Proving-ground schedules: checking, creation, lookups, status and deletion (a job kind).

1. `prepare_schedule` checks a request against the service (the campaign exists, has
   succeeded and has load spectra; every event's road is an ISO 8608 spec within the profile
   size limit or an accepted estimation; weights name the campaign's criteria) without writing
   anything: a refused request stores nothing.
2. `create_schedule` commits a queued `Job`, the `Schedule` and its one `JobUnit`
   (`roadload_service.schedules.scheduled`), *then* sends the unit and records the send. A
   crash in between leaves ``sent_at`` NULL, which the reaper repairs.
3. `roadload_service.schedules.flows` holds the worker body: `roadload.plan_schedule` on the
   campaign's result, the same call ``roadload schedule`` makes, so the documents are equal.

Over HTTP a road is never a file path: the service reads no file a request names.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

# Every table, so foreign keys to users, campaigns, estimations resolve in a worker process.
import roadload_service.models  # noqa: F401
from roadload import CampaignSettings
from roadload_service.audit.service import record
from roadload_service.campaigns import result_files
from roadload_service.campaigns.models import Campaign
from roadload_service.estimations.models import Estimation
from roadload_service.jobs import service as jobs
from roadload_service.jobs.flow import add_units, send_new
from roadload_service.jobs.models import Job, JobKind, JobStatus
from roadload_service.queries import count_of, where_given
from roadload_service.schedules.models import Schedule
from roadload_service.schedules.scheduled import KIND, UNIT
from roadload_service.schedules.storage import schedule_dir, schedule_relpath
from roadload_service.settings import Settings

# The job protocol's errors, under the names this kind's callers use: invalid events, target
# or weights (422); no schedule, or no campaign or estimation it names (404); not in a state
# that allows the operation, or a campaign that cannot be scheduled from (409).
ScheduleInputError = jobs.JobInputError
ScheduleNotFoundError = jobs.JobNotFoundError
ScheduleStateError = jobs.JobStateError

DEFAULT_PAYLOAD = "50%"
"""An event's payload when the request names none (`roadload.EventSpec`'s default)."""

# As `roadload.parse_event` reads them: the CLI's and the API's events obey the same rules.
_NAME = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")
_ISO_SPEC = re.compile(r"^([A-Ha-h])(?::([^:]+))?(?::([^:]+))?$")
_ESTIMATION = re.compile(r"^estimation:(\d{1,10})$")

DEFAULT_ISO_LENGTH_KM = 1.0
"""Length of a generated ISO road whose spec gives none (the core's default), km."""

MAX_SEED = 2**63 - 1
"""Largest seed of a generated ISO road (numpy accepts more; a row's JSON keeps it exact)."""


# -- checking -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class PreparedSchedule:
    """A checked schedule request, nothing stored yet (`prepare_schedule`).

    Attributes
    ----------
    campaign : Campaign
        The succeeded campaign it reproduces.
    events : list of dict
        Each event as stored: ``{name, road, speed_kmh, payload, lap_km}``.
    target : str
        ``"customer"`` or ``"envelope"``.
    quantile : float or None
        None: the campaign's design quantile.
    slopes : list of float or None
        None: the core's default slopes.
    weights : dict or None
        ``{criterion: weight}``.
    """

    campaign: Campaign
    events: list[dict[str, Any]]
    target: str
    quantile: float | None
    slopes: list[float] | None
    weights: dict[str, float] | None


def _campaign(
    session: Session, settings: Settings, campaign_id: int
) -> tuple[Campaign, CampaignSettings]:
    """Return a campaign that can be scheduled from, and its resolved settings.

    Read from the result's cached summary (`roadload_service.campaigns.result_files`): no
    array is read to judge a request.

    Raises
    ------
    ScheduleInputError
        No such campaign (a body naming a missing row is a bad body).
    ScheduleStateError
        It has not succeeded, its result file is missing or damaged, or it has no load
        spectra.
    """
    campaign = session.get(Campaign, campaign_id)
    if campaign is None:
        raise ScheduleInputError(f"no campaign {campaign_id}", field="campaign_id")
    if campaign.result_path is None:
        job = session.get(Job, campaign.job_id) if campaign.job_id is not None else None
        state = job.status if job is not None else "unknown"
        raise ScheduleStateError(
            f"campaign {campaign_id} has no result (status {state}); a schedule is derived "
            "from a succeeded campaign"
        )
    path, key = result_files.file_key(settings, campaign)
    doc = result_files.document(path, key)
    spectra = dict.get(doc, "spectra")
    # The spectra are a sidecar beside result.json, named by the document's manifest.
    sidecar = spectra.get("file") if isinstance(spectra, dict) else None
    if not isinstance(sidecar, str) or not (path.parent / sidecar).is_file():
        raise ScheduleStateError(
            f"campaign {campaign_id} has no load spectra (its result was computed before "
            "spectra were counted); run it again (a same-seed variant) to schedule from it"
        )
    try:
        return campaign, CampaignSettings.from_dict(dict(doc["settings"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ScheduleStateError(f"campaign {campaign_id}: damaged result file ({exc})") from None


def _iso_length_km(field: str, name: str, spec: re.Match[str]) -> float:
    text = spec[2]
    if not text:
        return DEFAULT_ISO_LENGTH_KM
    try:
        value = float(text)
    except ValueError:
        raise ScheduleInputError(
            f"event {name}: road length {text!r} is not a number (CLASS[:length_km[:seed]])",
            field=field,
        ) from None
    if not math.isfinite(value) or value <= 0:
        raise ScheduleInputError(
            f"event {name}: road length must be a positive number of km, got {text!r}",
            field=field,
        )
    return value


def _check_iso(
    settings: Settings,
    campaign_settings: CampaignSettings,
    field: str,
    name: str,
    spec: re.Match[str],
) -> None:
    """Check a generated road's length (against the band and the profile limit) and seed."""
    length_km = _iso_length_km(field, name, spec)
    if spec[3]:
        seed_text = spec[3]
        if not seed_text.isdigit() or int(seed_text) > MAX_SEED:
            raise ScheduleInputError(
                f"event {name}: seed must be a whole number from 0 to 2**63-1, got {seed_text!r}",
                field=field,
            )
    step = campaign_settings.spatial_step_m
    # A float first: a length near the float range's top has no whole number of samples.
    samples = length_km * 1000.0 / step
    limit = settings.max_profile_samples
    if not math.isfinite(samples) or math.ceil(samples) > limit:
        raise ScheduleInputError(
            f"event {name}: road too long: {length_km:g} km / {step:g} m = {samples:.3g} "
            f"samples, above the limit of {limit:.3g} on this service",
            field=field,
        )
    # The generator's own rule (`roadload.generate_profile`): one wavelength of the band's
    # lower edge and two samples; checked here so a refused road stores nothing.
    low = float(campaign_settings.band_per_m[0])
    n = round(length_km * 1000.0 / step)
    if n < 2 or n * step * low < 1.0:
        raise ScheduleInputError(
            f"event {name}: road too short: it must hold at least one wavelength of the "
            f"campaign's band's lower edge ({1.0 / low:g} m)",
            field=field,
        )


def _check_estimation(session: Session, field: str, name: str, estimation_id: int) -> None:
    row = session.get(Estimation, estimation_id) if estimation_id < 2**31 else None
    if row is None:
        raise ScheduleInputError(f"event {name}: no estimation {estimation_id}", field=field)
    if row.accepted_at is None or row.profile_path is None:
        raise ScheduleInputError(
            f"event {name}: estimation {estimation_id} is not accepted; only an accepted "
            "estimation's road can be an event",
            field=field,
        )


def _check_form(index: int, event: Mapping[str, Any], seen: set[str]) -> None:
    """Check what needs no campaign: the name, and that the road is an ISO spec or estimation.

    First, so that a file path is refused as such whatever else the request holds.
    """
    prefix = f"events[{index}]"
    name = str(event["name"])
    if not _NAME.match(name):
        raise ScheduleInputError(
            f"event {name!r}: a name is 1 to 64 letters, digits, _ . or -", field=f"{prefix}.name"
        )
    if name in seen:
        raise ScheduleInputError(f"event {name}: the name is used twice", field=f"{prefix}.name")
    seen.add(name)
    road = str(event["road"]).strip()
    if _ISO_SPEC.match(road) is None and _ESTIMATION.match(road) is None:
        raise ScheduleInputError(
            f"event {name}: road {road!r} is neither an ISO 8608 class CLASS[:length_km[:seed]] "
            "(e.g. C:2:7) nor estimation:<id>; the service reads no file named in a request",
            field=f"{prefix}.road",
        )


def _check_event(
    session: Session,
    settings: Settings,
    campaign_settings: CampaignSettings,
    index: int,
    event: Mapping[str, Any],
) -> dict[str, Any]:
    """Check an event's road against the campaign and the service; return it as stored."""
    name = str(event["name"])
    road = str(event["road"]).strip()
    field = f"events[{index}].road"
    iso = _ISO_SPEC.match(road)
    estimation = _ESTIMATION.match(road)
    if iso is not None:
        _check_iso(settings, campaign_settings, field, name, iso)
        road = road[0].upper() + road[1:]
    elif estimation is not None:
        _check_estimation(session, field, name, int(estimation[1]))
    lap = event.get("lap_km")
    return {
        "name": name,
        "road": road,
        "speed_kmh": float(event["speed_kmh"]),
        "payload": event.get("payload") or DEFAULT_PAYLOAD,
        "lap_km": None if lap is None else float(lap),
    }


def prepare_schedule(
    session: Session,
    settings: Settings,
    *,
    campaign_id: int,
    events: Sequence[Mapping[str, Any]],
    target: str = "customer",
    quantile: float | None = None,
    slopes: Sequence[float] | None = None,
    weights: Mapping[str, float] | None = None,
) -> PreparedSchedule:
    """Check a schedule request; nothing is written.

    Parameters
    ----------
    session : sqlalchemy.orm.Session
        Read only.
    settings : Settings
        Data directory and the service's limits.
    campaign_id : int
        A succeeded campaign with load spectra.
    events : sequence of mapping
        ``{name, road, speed_kmh, payload?, lap_km?}`` (`ScheduleCreate`'s events): speeds in
        km/h, lap costs in km, a road an ISO 8608 spec or ``estimation:<id>``.
    target : {"customer", "envelope"}
        The design customer's damage, or each criterion's quantile.
    quantile : float, optional
        In (0, 1); default the campaign's design quantile.
    slopes : sequence of float, optional
        Basquin slopes, each in (0, 20].
    weights : mapping, optional
        ``{criterion: weight > 0}``, criteria of the campaign.

    Returns
    -------
    PreparedSchedule

    Raises
    ------
    ScheduleStateError
        The campaign has not succeeded or has no load spectra.
    ScheduleInputError
        No such campaign; a bad event (``errors[].field`` ``events[i].road`` or
        ``events[i].name``), slope, quantile or weight.
    """
    seen: set[str] = set()
    for i, event in enumerate(events):
        _check_form(i, event, seen)
    campaign, campaign_settings = _campaign(session, settings, campaign_id)
    criteria = [str(c) for c in campaign_settings.criteria]
    if target not in ("customer", "envelope"):
        raise ScheduleInputError(
            f"target must be customer or envelope, got {target!r}", field="target"
        )
    if quantile is not None and not 0.0 < float(quantile) < 1.0:
        raise ScheduleInputError(
            f"quantile must lie strictly between 0 and 1, got {quantile!r}", field="quantile"
        )
    for beta in slopes or ():
        if not (math.isfinite(float(beta)) and 0.0 < float(beta) <= 20.0):
            raise ScheduleInputError(
                f"every slope must lie in (0, 20], got {beta!r}", field="slopes"
            )
    for name, weight in (weights or {}).items():
        if name not in criteria:
            raise ScheduleInputError(
                f"weights: the campaign has no criterion {name!r} (it has {', '.join(criteria)})",
                field="weights",
            )
        if not (math.isfinite(float(weight)) and float(weight) > 0):
            raise ScheduleInputError(
                f"weights: {name} must be a positive number, got {weight!r}", field="weights"
            )
    checked = [
        _check_event(session, settings, campaign_settings, i, event)
        for i, event in enumerate(events)
    ]
    return PreparedSchedule(
        campaign=campaign,
        events=checked,
        target=target,
        quantile=None if quantile is None else float(quantile),
        slopes=None if slopes is None else [float(b) for b in slopes],
        weights=None if weights is None else {k: float(v) for k, v in weights.items()},
    )


# -- creation -----------------------------------------------------------------------------------
def create_schedule(
    session: Session,
    settings: Settings,
    prepared: PreparedSchedule,
    *,
    owner_id: int,
    name: str = "",
    enqueue: bool = True,
) -> Schedule:
    """Store a prepared schedule, commit, then send its unit.

    Parameters
    ----------
    session : sqlalchemy.orm.Session
        Committed by this call (the commit precedes the send: a worker always finds the rows).
    settings : Settings
        The broker.
    prepared : PreparedSchedule
        From `prepare_schedule`.
    owner_id : int
        The schedule's owner.
    name : str
        Free label.
    enqueue : bool
        False stores everything but sends nothing (``sent_at`` NULL), the state a crash
        between commit and send leaves; the reaper sends it later. For tests.
    """
    job = Job(kind=JobKind.SCHEDULE.value, status=JobStatus.QUEUED.value, owner_id=owner_id)
    session.add(job)
    session.flush()
    schedule = Schedule(
        name=name,
        owner_id=owner_id,
        campaign_id=prepared.campaign.id,
        target=prepared.target,
        quantile=prepared.quantile,
        slopes=prepared.slopes,
        weights=prepared.weights,
        events=prepared.events,
        job_id=job.id,
    )
    session.add(schedule)
    session.flush()
    add_units(session, KIND, job, [(UNIT, 0)])
    record(
        session,
        owner_id,
        "schedule.create",
        schedule.id,
        campaign_id=prepared.campaign.id,
        target=prepared.target,
        events=[e["name"] for e in prepared.events],
    )
    # Commit before sending: a worker that picks the unit up must find its rows.
    session.commit()
    if enqueue:
        # On a broker error the caller gets a queued schedule; the reaper sends it.
        send_new(session, settings, KIND, job.id)
        session.refresh(schedule)
    return schedule


# -- lookups, cancel, delete --------------------------------------------------------------------
def get_schedule(session: Session, schedule_id: int) -> Schedule:
    """Return schedule ``schedule_id``; `ScheduleNotFoundError` if missing."""
    return jobs.get_subject(session, Schedule, schedule_id, "schedule")


def cancel_schedule(session: Session, settings: Settings, schedule_id: int) -> Schedule:
    """Ask a schedule to stop (noticed after the event being simulated).

    Raises
    ------
    ScheduleNotFoundError
    ScheduleStateError
        It has already finished.
    """
    schedule = get_schedule(session, schedule_id)
    jobs.cancel(session, schedule.job_id, f"schedule {schedule_id}", ScheduleStateError)
    return schedule


def delete_schedule(session: Session, settings: Settings, schedule_id: int) -> None:
    """Delete a finished schedule, its job (and unit) and its schedule.json.

    Raises
    ------
    ScheduleNotFoundError
    ScheduleStateError
        It is queued or running: its worker would write into a schedule that is gone.
    """
    schedule = get_schedule(session, schedule_id)
    jobs.delete_subject(session, schedule, f"schedule {schedule_id}", ScheduleStateError)
    # Files last: a failed commit must not leave a row whose file is gone.
    shutil.rmtree(settings.data_dir / schedule_dir(schedule_id), ignore_errors=True)


# -- status -------------------------------------------------------------------------------------
def describe(schedule: Schedule, job: Job | None) -> dict[str, Any]:
    """Return what the API shows of a schedule: its request and its job's status."""
    status = job.status if job is not None else JobStatus.FAILED.value
    progress = 1.0 if status == JobStatus.SUCCEEDED.value else (job.progress if job else 0.0)
    return {
        "id": schedule.id,
        "name": schedule.name,
        "owner_id": schedule.owner_id,
        "owner_name": schedule.owner_name,
        "campaign_id": schedule.campaign_id,
        "job_id": schedule.job_id,
        "status": status,
        "progress": float(progress),
        "error": job.error if job is not None else "its job is gone",
        "attempts": job.attempts if job is not None else 0,
        "cancel_requested": job.cancel_requested if job is not None else False,
        "target": schedule.target,
        "quantile": schedule.quantile,
        "slopes": None if schedule.slopes is None else list(schedule.slopes),
        "weights": None if schedule.weights is None else dict(schedule.weights),
        "events": list(schedule.events),
        "created_at": schedule.created_at,
        "started_at": job.started_at if job is not None else None,
        "finished_at": job.finished_at if job is not None else None,
    }


def status_of(session: Session, schedule_id: int) -> dict[str, Any]:
    """Return `describe` of schedule ``schedule_id``; `ScheduleNotFoundError` if missing."""
    schedule = get_schedule(session, schedule_id)
    job = session.get(Job, schedule.job_id) if schedule.job_id is not None else None
    return describe(schedule, job)


def list_schedules(
    session: Session,
    *,
    limit: int,
    offset: int,
    status: str | None = None,
    campaign_id: int | None = None,
    owner_id: int | None = None,
) -> tuple[list[dict[str, Any]], int]:
    """Return a page of schedules (newest first) as `describe` dicts, and their number."""
    query = where_given(
        select(Schedule, Job).join(Job, Job.id == Schedule.job_id),
        (Job.status, status),
        (Schedule.owner_id, owner_id),
        (Schedule.campaign_id, campaign_id),
    )
    total = count_of(session, query)
    rows = session.execute(
        query.order_by(Schedule.created_at.desc(), Schedule.id.desc()).limit(limit).offset(offset)
    )
    return [describe(row[0], row[1]) for row in rows], total


# -- results ------------------------------------------------------------------------------------
def schedule_bytes(session: Session, settings: Settings, schedule: Schedule) -> bytes:
    """Return the schedule's schedule.json as stored.

    Raises
    ------
    ScheduleStateError
        It has not succeeded, or its file is missing.
    """
    if schedule.result_path is None:
        job = session.get(Job, schedule.job_id) if schedule.job_id is not None else None
        state = job.status if job is not None else "unknown"
        raise ScheduleStateError(
            f"schedule {schedule.id} has no result yet (status {state}); results exist once it "
            "has succeeded"
        )
    try:
        return (settings.data_dir / schedule_relpath(schedule.id)).read_bytes()
    except FileNotFoundError:
        raise ScheduleStateError(f"schedule {schedule.id}: its schedule.json is missing") from None


def schedule_document(session: Session, settings: Settings, schedule: Schedule) -> dict[str, Any]:
    """Return the schedule's schedule.json, parsed."""
    doc: dict[str, Any] = json.loads(schedule_bytes(session, settings, schedule))
    return doc
