"""Road estimations under ``/api/v1/estimations``: start, list, read, profile, plots, accept.

Thin views: parse, call `roadload_service.estimations.service` and map its errors to problems:
not found → 404 (422 for ids named in a body), invalid input → 422, wrong state → 409.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import numpy as np
import numpy.typing as npt
from fastapi import APIRouter, Depends, Query, Response
from pydantic import BaseModel

from roadload import write_opencrg, write_profile_csv
from roadload_service.api.deps import OwnerFilter, SessionDep, SettingsDep
from roadload_service.api.errors import ProblemError
from roadload_service.api.limits import check_submit_rate
from roadload_service.auth.contexts import AdminSubmission, ReaderListing, WriterSubmission
from roadload_service.auth.deps import Reader, Writer, owned_or_admin
from roadload_service.datasets import catalog
from roadload_service.datasets.schemas import VersionOut
from roadload_service.datasets.service import (
    NotFoundError,
    SurveyFileError,
    VersionConflictError,
    version_document,
)
from roadload_service.estimations import evidence, plots, service
from roadload_service.estimations.models import Estimation
from roadload_service.estimations.schemas import (
    AcceptEstimation,
    EstimationCreate,
    EstimationList,
    EstimationOut,
    EvidenceOut,
    FromEstimations,
    VersionFromEstimationsOut,
)
from roadload_service.jobs.http import JobRoutes, accepted, add_job_routes, kind_errors
from roadload_service.jobs.limits import check_active_jobs
from roadload_service.jobs.models import JobStatus

router = APIRouter(prefix="/estimations", tags=["estimations"])
# The region's next version built from its accepted estimations: a dataset URL, but the
# estimations domain's rule (datasets knows nothing of estimations).
regions_router = APIRouter(prefix="/regions", tags=["datasets"])


class Figure(BaseModel):
    """A Plotly figure: ``Plotly.newPlot(el, fig.data, fig.layout)``."""

    data: list[dict[str, Any]]
    layout: dict[str, Any]


_service_errors = kind_errors(
    service.EstimationNotFoundError, service.EstimationInputError, "Invalid estimation input"
)


def _get(session: SessionDep, estimation_id: int) -> Estimation:
    with _service_errors():
        return service.get_estimation(session, estimation_id)


def _out(session: SessionDep, estimation_id: int) -> EstimationOut:
    with _service_errors():
        return EstimationOut.model_validate(service.status_of(session, estimation_id))


@router.post(
    "",
    status_code=202,
    response_model=EstimationOut,
    summary="Estimate the road of a measurement on the workers (engineer).",
    description=(
        "Uses the measurement's channel map (or the default channel names), the vehicle "
        "(default: roadload's) and the payload; 202 with `Location`, then poll the estimation "
        "for status and progress. A measurement or vehicle that does not exist, or a channel "
        "map that does not fit the file, is a 422; the submission rate and active-job limits "
        "of campaigns apply (429)."
    ),
)
def create_estimation(body: EstimationCreate, sub: WriterSubmission) -> Response:
    """Check, store and enqueue an estimation."""
    session, settings = sub.session, sub.settings
    # A job submission like a campaign's: the user's rate and active-job limits (429).
    check_submit_rate(sub.request, sub.user_id)
    try:
        check_active_jobs(session, settings, sub.user_id)
    finally:
        session.commit()  # end the count's read before the service's write transaction
    # The body's fields are the service's arguments of the same names.
    with _service_errors(not_found_status=422):
        row = service.create_estimation(session, settings, owner_id=sub.user_id, **dict(body))
    return accepted(sub, _out(session, row.id), "get_estimation", estimation_id=row.id)


@router.get("", response_model=EstimationList, summary="List estimations, newest first.")
def list_estimations(
    listing: ReaderListing,
    owner: OwnerFilter = None,
    measurement_id: Annotated[int | None, Query()] = None,
    status: Annotated[JobStatus | None, Query()] = None,
    accepted: Annotated[bool | None, Query()] = None,
) -> dict[str, Any]:
    """Return a page of estimations matching the filters."""
    return listing.answer(
        service.list_estimations,
        EstimationOut.model_validate,
        owner_id=owner,
        measurement_id=measurement_id,
        status=status.value if status is not None else None,
        accepted=accepted,
    )


add_job_routes(
    router,
    JobRoutes(
        noun="estimation",
        path="/{estimation_id}",
        out_model=EstimationOut,
        out=_out,
        owner_of=lambda session, estimation_id: _get(session, estimation_id).owner_id,
        # Estimations keep no files a cancel would touch: the settings are not needed.
        cancel=lambda session, _settings, estimation_id: service.cancel_estimation(
            session, estimation_id
        ),
        errors=_service_errors,
        get_summary="An estimation: status, progress and, once done, S0, θ, speed, IRI, ISO class.",
    ),
)


@router.post(
    "/{estimation_id}/accept",
    response_model=EstimationOut,
    summary="Accept a succeeded estimation as evidence for its region and road type (owner or "
    "admin; 409 if already accepted or not succeeded).",
    description=(
        "An estimation that found no θ modulation (θ null) is accepted only with the body "
        '`{"confirm": true}`: without it the answer is a 409 (`confirm_required: true`) whose '
        "detail says what would be stored."
    ),
)
def accept_estimation(
    estimation_id: int,
    principal: Writer,
    session: SessionDep,
    body: AcceptEstimation | None = None,
) -> EstimationOut:
    """Record the estimation as evidence of its measurement's region and road type."""
    row = _get(session, estimation_id)
    owned_or_admin(principal, row.owner_id)
    try:
        with _service_errors():
            evidence.accept_estimation(
                session, row, actor_id=principal.user.id, confirm=body is not None and body.confirm
            )
    except evidence.ConfirmationRequiredError as exc:
        raise _confirm_problem(exc) from exc
    return _out(session, estimation_id)


def _confirm_problem(exc: evidence.ConfirmationRequiredError) -> ProblemError:
    """409 naming what would be stored; the same request with ``confirm: true`` proceeds."""
    return ProblemError(
        409, str(exc), title="Confirmation needed", confirm_required=True, would_store=str(exc)
    )


@dataclass(frozen=True)
class _Profile:
    """A succeeded estimation (detached) and its profile: heights (m) every ``step`` m."""

    row: Estimation
    heights: npt.NDArray[np.float64]
    step: float


def _profile(
    estimation_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> _Profile:
    """Read estimation ``estimation_id``'s profile: the dependency of every route showing it."""
    row = _get(session, estimation_id)
    # Detached, then the transaction ends: the file is read and the figure computed with no
    # transaction open (a rollback would otherwise expire the row and reload it in a new one).
    session.expunge(row)
    session.rollback()
    with _service_errors():
        heights, step = service.load_profile(settings, row)
    return _Profile(row, heights, step)


ProfileDep = Annotated[_Profile, Depends(_profile)]


@router.get(
    "/{estimation_id}/profile",
    summary="The estimated road profile as CSV (distance_m,height_m) or OpenCRG (409 until done).",
    responses={200: {"content": {"text/csv": {}, "text/plain": {}}}},
)
def get_profile(
    profile: ProfileDep,
    format: Annotated[Literal["csv", "crg"], Query(description="csv or crg.")] = "csv",
) -> Response:
    """Write the profile with the core's writers."""
    row, out = profile.row, io.StringIO()
    if format == "csv":
        write_profile_csv(out, profile.heights, profile.step)
        media = "text/csv"
    else:
        write_opencrg(
            out,
            profile.heights,
            profile.step,
            comment=(
                f"roadload estimation {row.id} of measurement {row.measurement_id}: "
                f"S0={row.s0_m3:.4g} m^3, mean speed {row.mean_speed_kmh:.1f} km/h"
            ),
        )
        media = "text/plain"
    filename = f"estimation{row.id}.{format}"
    return Response(
        out.getvalue(),
        media_type=media,
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


@router.get(
    "/{estimation_id}/plots/psd",
    response_model=Figure,
    summary="Plotly figure: the estimate's PSD, the fitted ISO line and the ISO class bands.",
)
def plot_psd(profile: ProfileDep) -> dict[str, Any]:
    """Return the PSD figure."""
    return plots.psd_figure(profile.heights, profile.step, float(profile.row.s0_m3 or 0.0))


@router.get(
    "/{estimation_id}/plots/profile",
    response_model=Figure,
    summary="Plotly figure: the estimated profile against distance (decimated).",
)
def plot_profile(profile: ProfileDep) -> dict[str, Any]:
    """Return the profile figure."""
    return plots.profile_figure(profile.heights, profile.step)


@regions_router.post(
    "/{region_id}/versions/from-estimations",
    status_code=201,
    response_model=VersionFromEstimationsOut,
    summary="Create the region's next version from its accepted road estimations (admin).",
    description=(
        "One accepted estimation per upload is one drive. Per road type with drives, the S0, "
        "θ and speed means come from them, and each sample std too when there are at least "
        "ROADLOAD_EVIDENCE_MIN_DRIVES_FOR_STD drives (default 5; for θ, drives with a finite "
        "θ); otherwise that std keeps the latest version's value. `evidence.kept` and "
        "`evidence.message` say which road types and statistics kept their previous values "
        "and why; the version's `source` names the estimations and ends with that message. "
        "The other road types, the usage table and the survey are carried over from the "
        "latest version; 422 when the region has no accepted estimation. A build that would "
        "keep any previous value needs `confirm: true`: without it the answer is a 409 whose "
        "detail says what would be stored."
    ),
)
def create_version_from_estimations(
    region_id: int, body: FromEstimations, sub: AdminSubmission
) -> Response:
    """Aggregate the accepted evidence into a new immutable version."""
    try:
        region = catalog.region_by_id(sub.session, region_id)
    except NotFoundError as exc:
        raise ProblemError(404, str(exc)) from exc
    try:
        version, report = evidence.version_from_estimations(
            sub.session,
            sub.settings,
            region,
            actor_id=sub.user_id,
            reason=body.reason,
            confirm=body.confirm,
        )
    except evidence.ConfirmationRequiredError as exc:
        raise _confirm_problem(exc) from exc
    except evidence.InvalidDatasetError as exc:
        raise ProblemError(422, str(exc), title="Invalid dataset") from exc
    except service.EstimationInputError as exc:
        raise ProblemError(422, str(exc), title="Nothing to build a version from") from exc
    except VersionConflictError as exc:
        raise ProblemError(409, f"{exc}; retry") from exc
    except SurveyFileError as exc:
        # The stored file is the server's responsibility: no paths a client could not act on.
        raise ProblemError(
            500, "the version's survey file is missing or altered; tell an admin"
        ) from exc
    made = VersionFromEstimationsOut(
        **VersionOut.model_validate(version).model_dump(),
        dataset=version_document(version),
        evidence=EvidenceOut.model_validate(report.to_dict()),
    )
    return sub.respond(201, made, "get_version", region_id=version.region_id, number=version.number)
