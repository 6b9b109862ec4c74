"""Campaigns, their results, drill-down, plots and comparisons, under ``/api/v1``.

Thin views: parse the request, call `roadload_service.campaigns.service` (create, run, cancel),
`.results` (read side) or `.comparisons`, and map the service's errors to problems:
not found → 404, invalid input → 422, wrong status → 409.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query, Request, Response
from fastapi.responses import StreamingResponse
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from roadload import CampaignResult, RangeMeanMatrix
from roadload_service.api.deps import OwnerFilter, SessionDep, SettingsDep
from roadload_service.api.errors import ProblemError
from roadload_service.api.text import NulFreeStr
from roadload_service.auth.contexts import ReaderListing, WriterSubmission
from roadload_service.auth.deps import Reader, Writer, owned_or_admin
from roadload_service.auth.streams import guarded, open_stream
from roadload_service.campaigns import comparisons, plots, result_files, results, service
from roadload_service.campaigns.limits import (
    check_profile_size,
    check_submission,
    comparison_slot,
    surveyed_customers,
)
from roadload_service.campaigns.models import Comparison
from roadload_service.campaigns.schemas import (
    CampaignCreate,
    CampaignList,
    CampaignOut,
    ComparisonCreate,
    ComparisonList,
    ComparisonOut,
    Figure,
    SimulationList,
    VariantCreate,
)
from roadload_service.campaigns.service import CampaignStateError
from roadload_service.campaigns.status import campaign_status
from roadload_service.jobs import service as jobs
from roadload_service.jobs.http import JobRoutes, accepted, add_job_routes, kind_errors
from roadload_service.jobs.models import JobStatus
from roadload_service.settings import Settings

router = APIRouter(tags=["campaigns"])

Criterion = Annotated[
    NulFreeStr | None, Query(max_length=64, description="Default: the campaign's first criterion.")
]

EVENT_POLL_S = 0.5
"""How often the event stream reads the job row: fast enough for a progress bar, and one
cheap query per second or two per watcher is nothing to the database."""
EVENT_KEEPALIVE_S = 15.0
"""A comment line at least this often keeps proxies from closing a quiet stream."""
EVENT_MAX_LIFETIME_S = 3600.0
"""Longest a stream stays open; an EventSource reconnects by itself if the job still runs."""


# ``_service_errors(not_found_status=422)`` where the missing row is named in the body.
_service_errors = kind_errors(
    service.CampaignNotFoundError, service.CampaignInputError, "Invalid campaign input"
)


def _out(session: Session, campaign_id: int) -> CampaignOut:
    with _service_errors():
        return CampaignOut.model_validate(
            results.describe(session, results.get_campaign(session, campaign_id))
        )


# -- campaigns ----------------------------------------------------------------------------------
@router.post(
    "/campaigns",
    status_code=202,
    response_model=CampaignOut,
    summary="Start a campaign (engineer): inputs, vehicle, seed and any METHOD.md setting.",
)
def create_campaign(body: CampaignCreate, sub: WriterSubmission) -> Response:
    """Validate, store and enqueue a campaign; 202 with its status and ``Location``."""
    session, settings = sub.session, sub.settings
    overrides = body.settings_overrides()
    # The population a campaign naming no virtual_customers simulates: its dataset's survey.
    customers = surveyed_customers(session, body.region, body.region_id, body.dataset_version_id)
    check_submission(sub.request, session, settings, sub.user_id, overrides, customers)
    # A region, version or vehicle named in the body that does not exist is a bad request
    # body (422), not a missing resource at this URL. The body's other fields are the
    # service's arguments of the same names.
    with _service_errors(not_found_status=422):
        campaign = service.create_campaign(
            session,
            settings,
            owner_id=sub.user_id,
            settings_overrides=overrides,
            **body.campaign_fields(),
        )
    return accepted(sub, _out(session, campaign.id), "get_campaign", campaign_id=campaign.id)


@router.get("/campaigns", response_model=CampaignList, summary="List campaigns, newest first.")
def list_campaigns(
    listing: ReaderListing,
    status: Annotated[JobStatus | None, Query()] = None,
    region: Annotated[NulFreeStr | None, Query(max_length=64, description="Region name.")] = None,
    owner: OwnerFilter = None,
) -> dict[str, Any]:
    """Return a page of campaigns matching the filters."""
    job_status = status.value if status is not None else None
    with _service_errors():
        return listing.answer(
            results.list_campaigns,
            CampaignOut.model_validate,
            status=job_status,
            region=region,
            owner_id=owner,
        )


add_job_routes(
    router,
    JobRoutes(
        noun="campaign",
        path="/campaigns/{campaign_id}",
        out_model=CampaignOut,
        out=_out,
        owner_of=lambda session, campaign_id: results.get_campaign(session, campaign_id).owner_id,
        cancel=service.cancel_campaign,
        errors=_service_errors,
        get_summary="A campaign: inputs, status, progress and ETA.",
        delete=results.delete_campaign,
        delete_doc="Delete the campaign, its job, chunks and result.",
    ),
)


@router.post(
    "/campaigns/{campaign_id}/variants",
    status_code=202,
    response_model=CampaignOut,
    summary="Rerun a campaign with another vehicle: same seed, dataset version and settings.",
)
def create_variant(campaign_id: int, body: VariantCreate, sub: WriterSubmission) -> Response:
    """Start a variant (common random numbers: the same roads and speeds)."""
    session, settings = sub.session, sub.settings
    with _service_errors():
        parent = results.get_campaign(session, campaign_id)
    # A variant simulates as much as its parent, under the limits in force now.
    check_submission(sub.request, session, settings, sub.user_id, dict(parent.settings))
    # The parent exists: a missing vehicle is the body's. The body's fields are the
    # service's arguments of the same names.
    with _service_errors(not_found_status=422):
        campaign = service.create_variant(
            session, settings, campaign_id, owner_id=sub.user_id, **dict(body)
        )
    return accepted(sub, _out(session, campaign.id), "get_campaign", campaign_id=campaign.id)


def _sse(event: str, data: dict[str, Any], event_id: int) -> bytes:
    payload = json.dumps(data, default=str, separators=(",", ":"))
    return f"id: {event_id}\nevent: {event}\ndata: {payload}\n\n".encode()


@router.get(
    "/campaigns/{campaign_id}/events",
    summary="Server-Sent Events of a campaign's status and progress, until it finishes.",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}}},
)
async def campaign_events(
    campaign_id: int,
    principal: Reader,
    session: SessionDep,
    request: Request,
    max_seconds: Annotated[
        float, Query(gt=0, le=EVENT_MAX_LIFETIME_S, description="Close the stream after this.")
    ] = EVENT_MAX_LIFETIME_S,
) -> StreamingResponse:
    """Stream ``status`` events (on a status change) and ``progress`` events (on progress).

    Each event's data is the campaign's status as ``GET /campaigns/{id}`` reports it (status,
    progress, eta_s, error, chunks). The stream ends with an ``end`` event after a terminal
    status, or a ``timeout`` event after ``max_seconds``. The caller's credentials are
    checked again every few seconds (``ROADLOAD_EVENT_STREAM_RECHECK_S``): once signed out,
    revoked, expired or disabled, the stream ends with an ``unauthorized`` event. A user has
    at most ``ROADLOAD_MAX_EVENT_STREAMS_PER_USER`` streams open (429 beyond).
    """
    # The request's session (the one that authenticated the caller) would otherwise keep its
    # pooled connection, and on SQLite an open read snapshot, for the stream's whole life:
    # yield-dependencies are closed only after the response. Each poll opens its own.
    await run_in_threadpool(session.close)
    factory = request.app.state.read_sessionmaker

    def read() -> dict[str, Any]:
        with factory() as session, _service_errors():
            status = campaign_status(session, campaign_id)
        keys = ("status", "progress", "eta_s", "error", "chunks_done", "chunks_total")
        return {"campaign_id": campaign_id} | {k: status[k] for k in keys}

    first = await run_in_threadpool(read)  # a missing campaign is a 404 before streaming
    guard = await open_stream(request, principal)  # 429 beyond the user's open streams

    async def stream() -> AsyncIterator[bytes]:
        started = last_sent = time.monotonic()
        event_id = 0
        previous: dict[str, Any] | None = None
        current = first
        while True:
            if previous is None or current["status"] != previous["status"]:
                event_id += 1
                yield _sse("status", current, event_id)
                last_sent = time.monotonic()
            elif current != previous:
                event_id += 1
                yield _sse("progress", current, event_id)
                last_sent = time.monotonic()
            previous = current
            if current["status"] in jobs.TERMINAL:
                yield _sse("end", current, event_id + 1)
                return
            if time.monotonic() - started >= max_seconds:
                yield _sse("timeout", current, event_id + 1)
                return
            if time.monotonic() - last_sent >= EVENT_KEEPALIVE_S:
                yield b": keep-alive\n\n"
                last_sent = time.monotonic()
            await asyncio.sleep(EVENT_POLL_S)
            if await request.is_disconnected():
                return
            try:
                current = await run_in_threadpool(read)
            except ProblemError:  # deleted while watched
                yield _sse("end", {"campaign_id": campaign_id, "status": "deleted"}, event_id + 1)
                return

    return StreamingResponse(
        guarded(guard, stream()),
        media_type="text/event-stream",
        # no-transform and X-Accel-Buffering: proxies must pass events on as they come.
        headers={"Cache-Control": "no-cache, no-transform", "X-Accel-Buffering": "no"},
    )


# -- results ------------------------------------------------------------------------------------
@router.get(
    "/campaigns/{campaign_id}/results",
    summary="The campaign's result.json, as `roadload campaign run` writes it (409 until done).",
    description=(
        "Result schema 2 (`schema_version` 2, `random_streams` 2): every schema-1 member keeps "
        "its meaning. Above 100 000 virtual customers the per-customer members (`customers`, "
        "`customer_simulation`, `customer_assignment`, `customer_usage_percent`) are not inline "
        "but in a binary sidecar, described by `customer_arrays` and served by "
        "`GET /campaigns/{id}/result.json.customers.bin`; `/summary` and `/customers` read "
        "them for you. Results stored by the previous release (schema 1) are served as stored."
    ),
    responses={200: {"content": {"application/json": {}}}},
)
def get_results(
    campaign_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Return the stored document unchanged (its float64 values as written)."""
    with _service_errors():
        content = result_files.result_bytes(settings, results.get_campaign(session, campaign_id))
    return Response(content, media_type="application/json")


def _disposition(filename: str) -> dict[str, str]:
    return {"Content-Disposition": f'attachment; filename="{filename}"'}


def _attachment(content: str, filename: str, media_type: str) -> Response:
    return Response(content, media_type=media_type, headers=_disposition(filename))


@router.get(
    "/campaigns/{campaign_id}/simulations.csv",
    summary="One row per simulated profile: s, situation, S0, θ, speed, damage per criterion.",
    description=(
        "Columns `s, situation, road_type, payload, s0_m3, theta, speed_kmh` and one "
        "`damage_<criterion>` per criterion, a row per (s, situation). A campaign with "
        "`roads_per_situation` k > 1 has a row per road (s, situation, road) instead, with a "
        "`road` column (0..k−1) after `situation`: `s0_m3` and `theta` are the road's, "
        "`speed_kmh` and the damages (the situation's, summed over its k roads) repeat on its "
        "k rows. With k = 1 there is no `road` column."
    ),
    responses={200: {"content": {"text/csv": {}}}},
)
def get_simulations_csv(
    campaign_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Return the simulated profiles as CSV."""
    with _service_errors():
        doc = result_files.result_document(settings, results.get_campaign(session, campaign_id))
    return _attachment(
        results.simulations_csv(doc), f"campaign{campaign_id}_simulations.csv", "text/csv"
    )


@router.get(
    "/campaigns/{campaign_id}/simulations",
    response_model=SimulationList,
    # `roads` exists only for roads_per_situation > 1: a one-road campaign's items stay as
    # they were (no other member of the list or its items is ever null).
    response_model_exclude_none=True,
    summary="Simulated profiles ranked by damage (drill-down to the most severe customers).",
    description=(
        "One item per (s, situation). With `roads_per_situation` k > 1 the damage is the sum "
        "over the situation's k roads, `s0_m3` and `theta` are road 0's and `roads` lists "
        "every road's `{road, s0_m3, theta}` (absent when k = 1)."
    ),
)
def list_simulations(
    campaign_id: int,
    principal: Reader,
    session: SessionDep,
    settings: SettingsDep,
    criterion: Criterion = None,
    order: Annotated[
        Literal["severity", "index"], Query(description="Most damaging first, or by (s, j).")
    ] = "severity",
    limit: Annotated[int, Query(ge=1, le=100_000)] = 50,
) -> SimulationList:
    """Return up to ``limit`` profiles with their draws (S0 m³, θ, speed km/h) and damage."""
    with _service_errors():
        doc = result_files.result_document(settings, results.get_campaign(session, campaign_id))
        name, total, items = results.rank_simulations(doc, criterion, order, limit)
    return SimulationList.model_validate(
        {"criterion": name, "order": order, "total": total, "items": items}
    )


RoadIndex = Annotated[
    int,
    Query(
        ge=0,
        description="Which of the situation's roads_per_situation roads, 0..k−1 (404 beyond).",
    ),
]


def _road(
    campaign_id: int,
    s: int,
    j: int,
    road: int,
    fmt: str,
    session: SessionDep,
    settings: SettingsDep,
) -> Response:
    """Regenerate a road (in this worker thread) and stream its file.

    The profile is regenerated before the response starts, so a bad index or state is a
    problem, not a truncated file; its text is made a chunk at a time as the client reads
    (a sync iterator: Starlette takes each chunk in a worker thread, off the event loop).
    Only the heights array is held, bounded by ``max_profile_samples`` (checked first, as a
    campaign may predate the limit).
    """
    with _service_errors():
        campaign = results.get_campaign(session, campaign_id)
        check_profile_size(settings, campaign.settings)
        file = results.road_file(session, settings, campaign, s, j, fmt, road=road)
    headers = _disposition(file.filename) | {
        # The draws behind the file, so a client can check it is the profile it drilled into.
        "X-Roadload-S0-m3": repr(file.s0_m3),
        "X-Roadload-Theta": repr(file.theta),
        "X-Roadload-Speed-kmh": repr(file.speed_kmh),
    }
    body = (chunk.encode() for chunk in file.chunks)
    return StreamingResponse(body, media_type=file.media_type, headers=headers)


@router.get(
    "/campaigns/{campaign_id}/simulations/{s}/situations/{j}/road.csv",
    summary="The road simulated customer s drove in situation j (road `road` of its k), "
    "regenerated, as CSV (409 unless the campaign succeeded).",
    responses={200: {"content": {"text/csv": {}}}},
)
def get_road_csv(
    campaign_id: int,
    s: int,
    j: int,
    principal: Reader,
    session: SessionDep,
    settings: SettingsDep,
    road: RoadIndex = 0,
) -> Response:
    """Regenerate the profile (``distance_m,height_m``) from the campaign's seed."""
    return _road(campaign_id, s, j, road, "csv", session, settings)


@router.get(
    "/campaigns/{campaign_id}/simulations/{s}/situations/{j}/road.crg",
    summary="The road simulated customer s drove in situation j (road `road` of its k), "
    "regenerated, as OpenCRG (409 unless the campaign succeeded).",
    responses={200: {"content": {"text/plain": {}}}},
)
def get_road_crg(
    campaign_id: int,
    s: int,
    j: int,
    principal: Reader,
    session: SessionDep,
    settings: SettingsDep,
    road: RoadIndex = 0,
) -> Response:
    """Regenerate the profile as an ASAM OpenCRG ASCII file for an MBS tool."""
    return _road(campaign_id, s, j, road, "crg", session, settings)


# -- plots --------------------------------------------------------------------------------------
@router.get(
    "/campaigns/{campaign_id}/plots/quantile",
    response_model=Figure,
    summary="Population quantile plot (fig. 6): damage vs normal-probability axis, interval.",
)
def plot_quantile(
    campaign_id: int,
    principal: Reader,
    session: SessionDep,
    settings: SettingsDep,
    criterion: Criterion = None,
) -> dict[str, Any]:
    """Return the Plotly figure of the campaign's virtual customers."""
    with _service_errors():
        campaign = results.get_campaign(session, campaign_id)
        doc = result_files.result_document(settings, campaign)
        name = result_files.check_criterion(doc, criterion)
        label = comparisons.label(campaign, str(doc["region"]))
    return plots.quantile_figure([(label, doc)], name, colors=[plots.campaign_color(campaign.id)])


@router.get(
    "/campaigns/{campaign_id}/plots/contributions",
    response_model=Figure,
    summary="Each life situation's share of the population damage (bars).",
)
def plot_contributions(
    campaign_id: int,
    principal: Reader,
    session: SessionDep,
    settings: SettingsDep,
    criterion: Annotated[
        NulFreeStr | None, Query(max_length=64, description="Default: every criterion.")
    ] = None,
) -> dict[str, Any]:
    """Return the Plotly bar chart, one group of bars per criterion."""
    with _service_errors():
        doc = result_files.result_document(settings, results.get_campaign(session, campaign_id))
        criteria = (
            [result_files.check_criterion(doc, criterion)]
            if criterion is not None
            else list(doc["settings"]["criteria"])
        )
    return plots.contributions_figure(doc, criteria, color=plots.campaign_color(campaign_id))


@router.get(
    "/campaigns/{campaign_id}/plots/convergence",
    response_model=Figure,
    summary="Design-quantile damage and its bootstrap interval against N.",
)
def plot_convergence(
    campaign_id: int,
    principal: Reader,
    session: SessionDep,
    settings: SettingsDep,
    criterion: Criterion = None,
) -> dict[str, Any]:
    """Return the Plotly figure of the convergence curve."""
    with _service_errors():
        doc = result_files.result_document(settings, results.get_campaign(session, campaign_id))
        name = result_files.check_criterion(doc, criterion)
    return plots.convergence_figure(doc, name, color=plots.campaign_color(campaign_id))


def _with_spectra(session: Session, settings: Settings, campaign_id: int) -> CampaignResult:
    """Return the campaign's result, or 409 when it holds no range spectra."""
    result = result_files.campaign_result(settings, results.get_campaign(session, campaign_id))
    if not result.has_spectra:
        raise CampaignStateError(
            f"campaign {campaign_id}'s result has no range spectra (it was computed by an "
            "earlier release); run it again to have them"
        )
    return result


@router.get(
    "/campaigns/{campaign_id}/plots/spectra",
    response_model=Figure,
    summary="Range-exceedance spectra of the 50, 90 and 99 % customers at the target mileage "
    "(log-log; 409 for a result without spectra).",
)
def plot_spectra(
    campaign_id: int,
    principal: Reader,
    session: SessionDep,
    settings: SettingsDep,
    criterion: Criterion = None,
) -> dict[str, Any]:
    """Return the Plotly figure of the quantile customers' cumulative range spectra."""
    with _service_errors():
        result = _with_spectra(session, settings, campaign_id)
        name = result_files.check_criterion(
            result_files.result_document(settings, results.get_campaign(session, campaign_id)),
            criterion,
        )
    return plots.exceedance_figure(result, name, color=plots.campaign_color(campaign_id))


@router.get(
    "/campaigns/{campaign_id}/spectra.csv",
    summary="The 50, 90 and 99 % customers' range spectra of every criterion, one row per bin "
    "(cycles at the target mileage; 409 for a result without spectra).",
    response_class=Response,
    responses={200: {"content": {"text/csv": {}}}},
)
def get_spectra_csv(
    campaign_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Return `plots.spectra_csv` of the campaign as an attachment."""
    with _service_errors():
        content = plots.spectra_csv(_with_spectra(session, settings, campaign_id))
    return _attachment(content, f"campaign{campaign_id}_spectra.csv", "text/csv")


Quantile = Annotated[
    float,
    Query(
        gt=0.0,
        lt=1.0,
        description="Population quantile of the customer, strictly between 0 and 1: the "
        "virtual customer at that nearest rank of the criterion's damage.",
    ),
]


def _range_mean(
    session: Session,
    settings: Settings,
    campaign_id: int,
    criterion: str | None,
    quantile: float,
) -> tuple[RangeMeanMatrix, CampaignResult]:
    """Return the quantile customer's range × mean matrix, and the result it is of.

    The customer's roads are regenerated here, in this worker thread, one profile at a time,
    so the profile-size rule of the road downloads applies.
    """
    campaign = results.get_campaign(session, campaign_id)
    result = _with_spectra(session, settings, campaign_id)
    check_profile_size(settings, campaign.settings)
    name = result_files.check_criterion(result_files.result_document(settings, campaign), criterion)
    customer = result.quantile_customer(quantile, name)
    return result_files.range_mean(settings, campaign, customer, name), result


@router.get(
    "/campaigns/{campaign_id}/plots/range-mean",
    response_model=Figure,
    summary="Rainflow range × mean matrix of the quantile customer (default 99 %) at the target "
    "mileage, as a heatmap (colour: log10 of cycles; 409 unless the result has spectra).",
)
def plot_range_mean(
    campaign_id: int,
    principal: Reader,
    session: SessionDep,
    settings: SettingsDep,
    criterion: Criterion = None,
    quantile: Quantile = 0.99,
) -> dict[str, Any]:
    """Return the Plotly heatmap of `roadload.customer_range_mean`."""
    with _service_errors():
        matrix, result = _range_mean(session, settings, campaign_id, criterion, quantile)
    return plots.range_mean_figure(
        matrix,
        quantile=quantile,
        mileage_km=result.settings.mileage_km,
        color=plots.campaign_color(campaign_id),
    )


@router.get(
    "/campaigns/{campaign_id}/range-mean.csv",
    summary="The quantile customer's range × mean matrix, one row per cell: range_low, "
    "range_high, mean_low, mean_high, cycles (at the target mileage; 409 unless the result "
    "has spectra).",
    response_class=Response,
    responses={200: {"content": {"text/csv": {}}}},
)
def get_range_mean_csv(
    campaign_id: int,
    principal: Reader,
    session: SessionDep,
    settings: SettingsDep,
    criterion: Criterion = None,
    quantile: Quantile = 0.99,
) -> Response:
    """Return `plots.range_mean_csv` as an attachment; the customer in a header and the name."""
    with _service_errors():
        matrix, _ = _range_mean(session, settings, campaign_id, criterion, quantile)
    name = f"campaign{campaign_id}_range_mean_{matrix.criterion}_q{quantile:g}.csv"
    response = _attachment(plots.range_mean_csv(matrix), name, "text/csv")
    response.headers["X-Roadload-Customer"] = str(matrix.customer)
    return response


@router.get(
    "/campaigns/{campaign_id}/life",
    summary="Mean fatigue life per population quantile against the campaign's own D(q*) and "
    "a reference campaign's (no interval: a comparison gives it).",
)
def get_life_table(
    campaign_id: int,
    principal: Reader,
    session: SessionDep,
    settings: SettingsDep,
    criterion: Criterion = None,
    reference_campaign_id: Annotated[
        int | None, Query(description="Default: the campaign itself.")
    ] = None,
    design_quantile: Annotated[
        float | None, Query(gt=0, lt=1, description="Default: the campaign's setting.")
    ] = None,
) -> dict[str, Any]:
    """Return `comparisons.life_table`: life in km per quantile, both targets."""
    with _service_errors():
        return comparisons.life_table(
            session,
            settings,
            campaign_id,
            reference_campaign_id=reference_campaign_id,
            criterion=criterion,
            design_quantile=design_quantile,
        )


# -- comparisons --------------------------------------------------------------------------------
@router.post(
    "/comparisons",
    status_code=201,
    response_model=ComparisonOut,
    summary="Life tables of campaigns against a reference (422 if mileage, β or criteria differ).",
)
def create_comparison(body: ComparisonCreate, sub: WriterSubmission) -> Response:
    """Compare succeeded campaigns and store the result; 409 if one has not succeeded.

    Computed here, synchronously: it counts against the user's submission rate and, while
    it computes, as one of their active jobs (429 above either limit).
    """
    session, settings = sub.session, sub.settings
    with (
        comparison_slot(sub.request, session, settings, sub.user_id),
        _service_errors(not_found_status=422),
    ):
        # The body's fields are the service's arguments of the same names.
        row = comparisons.create_comparison(session, settings, owner_id=sub.user_id, **dict(body))
    out = ComparisonOut.model_validate(row)
    return sub.respond(201, out, "get_comparison", comparison_id=row.id)


@router.get(
    "/comparisons", response_model=ComparisonList, summary="List comparisons, newest first."
)
def list_comparisons(listing: ReaderListing, owner: OwnerFilter = None) -> dict[str, Any]:
    """Return a page of comparisons."""
    out = ComparisonOut.model_validate
    return listing.answer(comparisons.list_comparisons, out, owner_id=owner)


@router.get(
    "/comparisons/{comparison_id}",
    response_model=ComparisonOut,
    summary="A comparison and its life tables (damage and mean fatigue life per quantile).",
)
def get_comparison(comparison_id: int, principal: Reader, session: SessionDep) -> ComparisonOut:
    """Return comparison ``comparison_id``."""
    with _service_errors():
        return ComparisonOut.model_validate(comparisons.get_comparison(session, comparison_id))


@router.delete(
    "/comparisons/{comparison_id}",
    status_code=204,
    summary="Delete a comparison; its campaigns stay (owner or admin).",
)
def delete_comparison(comparison_id: int, principal: Writer, session: SessionDep) -> Response:
    """Delete comparison ``comparison_id``."""
    with _service_errors():
        row = comparisons.get_comparison(session, comparison_id)
        owned_or_admin(principal, row.owner_id)
        comparisons.delete_comparison(session, comparison_id)
    return Response(status_code=204)


@dataclass(frozen=True)
class _Compared:
    """A comparison and its campaigns' curves, as its plots draw them."""

    row: Comparison
    curves: list[tuple[str, dict[str, Any]]]


def _compared(
    comparison_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> _Compared:
    """Read comparison ``comparison_id`` and its curves: the dependency of its plots."""
    with _service_errors():
        row = comparisons.get_comparison(session, comparison_id)
        return _Compared(row, comparisons.comparison_curves(session, settings, row))


ComparedDep = Annotated[_Compared, Depends(_compared)]


@router.get(
    "/comparisons/{comparison_id}/plots/quantile",
    response_model=Figure,
    summary="Quantile plots of the compared campaigns overlaid (fig. 6).",
)
def plot_comparison_quantile(compared: ComparedDep) -> dict[str, Any]:
    """Return one curve per campaign, in the comparison's criterion."""
    return plots.quantile_figure(
        compared.curves,
        compared.row.criterion,
        show_interval=False,
        colors=_comparison_colors(compared.row),
    )


@router.get(
    "/comparisons/{comparison_id}/plots/life",
    response_model=Figure,
    summary="Mean fatigue life against the cumulative proportion of the population (fig. 7).",
)
def plot_comparison_life(compared: ComparedDep) -> dict[str, Any]:
    """Return one life curve per campaign and the target-mileage line."""
    result = compared.row.result
    if result is None:  # a wrong state, as the service's state errors read (409)
        raise ProblemError(409, f"comparison {compared.row.id} has no result")
    return plots.life_figure(result, compared.curves, colors=_comparison_colors(compared.row))


def _comparison_colors(row: Comparison) -> list[str]:
    """Return each compared campaign's colour, in the tables' (and curves') order."""
    tables = (row.result or {}).get("tables", [])
    return [plots.campaign_color(int(t["campaign_id"])) for t in tables]
