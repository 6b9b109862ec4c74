"""Proving-ground schedules under ``/api/v1/schedules``: derive, list, read, cancel, results, plot.

Thin views: parse, call `roadload_service.schedules.service` and map its errors to problems:
not found → 404, invalid input → 422 (a missing campaign or estimation named in the body
too, with its field), wrong state (a campaign that has not succeeded or has no spectra) → 409.
Everything is checked before the submission takes a token of the user's bucket.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Response
from sqlalchemy.orm import Session

from roadload_service.api.deps import OwnerFilter, SessionDep, SettingsDep
from roadload_service.api.limits import check_submit_rate
from roadload_service.auth.contexts import ReaderListing, WriterSubmission
from roadload_service.auth.deps import Reader
from roadload_service.campaigns.schemas import Figure
from roadload_service.jobs.http import JobRoutes, accepted, add_job_routes, kind_errors
from roadload_service.jobs.limits import check_active_jobs
from roadload_service.jobs.models import JobStatus
from roadload_service.schedules import plots, service
from roadload_service.schedules.schemas import ScheduleCreate, ScheduleList, ScheduleOut

router = APIRouter(prefix="/schedules", tags=["schedules"])

_service_errors = kind_errors(
    service.ScheduleNotFoundError, service.ScheduleInputError, "Invalid schedule input"
)


def _out(session: Session, schedule_id: int) -> ScheduleOut:
    with _service_errors():
        return ScheduleOut.model_validate(service.status_of(session, schedule_id))


@router.post(
    "",
    status_code=202,
    response_model=ScheduleOut,
    summary="Derive a proving-ground schedule from a campaign (engineer), run on the workers.",
    description=(
        "The whole laps of the events that reproduce the campaign's target damage on every "
        "criterion and Basquin slope (`roadload schedule`). A road is an ISO 8608 spec "
        "CLASS[:length_km[:seed]] or estimation:<id> (an accepted estimation's profile); "
        "a campaign that has not succeeded or has no load spectra is a 409; the submission "
        "rate and active-job limits of campaigns apply (429)."
    ),
)
def create_schedule(body: ScheduleCreate, sub: WriterSubmission) -> Response:
    """Check, store and enqueue a schedule; 202 with its status and ``Location``."""
    session, settings = sub.session, sub.settings
    with _service_errors(not_found_status=422):
        prepared = service.prepare_schedule(
            session,
            settings,
            campaign_id=body.campaign_id,
            events=[e.model_dump() for e in body.events],
            target=body.target,
            quantile=body.quantile,
            slopes=body.slopes,
            weights=body.weights,
        )
    # End the checks' reads: the bucket's take is a write transaction of its own.
    session.commit()
    check_submit_rate(sub.request, sub.user_id, session)
    try:
        check_active_jobs(session, settings, sub.user_id)
    finally:
        session.commit()  # end the count's read before the service's write transaction
    with _service_errors(not_found_status=422):
        schedule = service.create_schedule(
            session, settings, prepared, owner_id=sub.user_id, name=body.name
        )
    return accepted(sub, _out(session, schedule.id), "get_schedule", schedule_id=schedule.id)


@router.get("", response_model=ScheduleList, summary="List schedules, newest first.")
def list_schedules(
    listing: ReaderListing,
    status: Annotated[JobStatus | None, Query()] = None,
    campaign_id: Annotated[int | None, Query(ge=1, lt=2**31)] = None,
    owner: OwnerFilter = None,
) -> dict[str, Any]:
    """Return a page of schedules matching the filters."""
    with _service_errors():
        return listing.answer(
            service.list_schedules,
            ScheduleOut.model_validate,
            status=status.value if status is not None else None,
            campaign_id=campaign_id,
            owner_id=owner,
        )


add_job_routes(
    router,
    JobRoutes(
        noun="schedule",
        path="/{schedule_id}",
        out_model=ScheduleOut,
        out=_out,
        owner_of=lambda session, schedule_id: service.get_schedule(session, schedule_id).owner_id,
        cancel=service.cancel_schedule,
        errors=_service_errors,
        get_summary="A schedule: campaign, target, events and its job's status.",
        delete=service.delete_schedule,
        delete_doc="Delete the schedule, its job and its schedule.json.",
    ),
)


@router.get(
    "/{schedule_id}/results",
    summary="The schedule's schedule.json, as `roadload schedule` writes it (409 until done).",
    responses={200: {"content": {"application/json": {}}}},
)
def get_results(
    schedule_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Return the stored document unchanged."""
    with _service_errors():
        schedule = service.get_schedule(session, schedule_id)
        content = service.schedule_bytes(session, settings, schedule)
    return Response(content, media_type="application/json")


@router.get(
    "/{schedule_id}/plots/spectra",
    response_model=Figure,
    summary="Range-exceedance spectra of the target and the schedule per criterion (log-log).",
)
def plot_spectra(
    schedule_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> dict[str, Any]:
    """Return the Plotly figure of the target's and the schedule's load spectra."""
    with _service_errors():
        schedule = service.get_schedule(session, schedule_id)
        doc = service.schedule_document(session, settings, schedule)
    return plots.spectra_figure(doc)
