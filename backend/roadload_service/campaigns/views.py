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
from contextlib import AbstractContextManager
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import StreamingResponse
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from roadload_service.api.deps import PageDep, SessionDep, SettingsDep, paginated
from roadload_service.api.errors import ProblemError
from roadload_service.api.text import NulFreeStr
from roadload_service.auth.deps import IdempotencyDep, Reader, Writer, owned_or_admin
from roadload_service.auth.streams import guarded, open_stream
from roadload_service.campaigns import comparisons, plots, results, service
from roadload_service.campaigns.limits import (
    check_profile_size,
    check_submission,
    comparison_slot,
    surveyed_customers,
)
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
from roadload_service.campaigns.status import campaign_status
from roadload_service.jobs import service as jobs
from roadload_service.jobs.http import accepted, service_errors
from roadload_service.jobs.models import JobStatus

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


def _service_errors(not_found: int = 404) -> AbstractContextManager[None]:
    """Map the service's errors to problems (``not_found`` lets body references be 422)."""
    return service_errors(
        service.CampaignNotFoundError,
        service.CampaignInputError,
        "Invalid campaign input",
        not_found_status=not_found,
    )


def _location(request: Request, name: str, **params: int) -> str:
    return str(request.url_for(name, **params).path)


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
def create_campaign(
    body: CampaignCreate,
    principal: Writer,
    session: SessionDep,
    settings: SettingsDep,
    idem: IdempotencyDep,
    request: Request,
) -> Response:
    """Validate, store and enqueue a campaign; 202 with its status and ``Location``."""
    overrides = body.settings_overrides()
    # The population a campaign naming no virtual_customers simulates: its dataset's survey.
    customers = surveyed_customers(session, body.region, body.region_id, body.dataset_version_id)
    check_submission(request, session, settings, principal.user.id, overrides, customers)
    # A region, version or vehicle named in the body that does not exist is a bad request
    # body (422), not a missing resource at this URL.
    with _service_errors(not_found=422):
        campaign = service.create_campaign(
            session,
            settings,
            owner_id=principal.user.id,
            region=body.region,
            region_id=body.region_id,
            dataset_version_id=body.dataset_version_id,
            vehicle_id=body.vehicle_id,
            vehicle_overrides=body.vehicle_overrides,
            seed=body.seed,
            settings_overrides=overrides,
            chunk_size=body.chunk_size,
            name=body.name,
        )
    out = _out(session, campaign.id)
    return accepted(idem, request, out, "get_campaign", campaign_id=campaign.id)


@router.get("/campaigns", response_model=CampaignList, summary="List campaigns, newest first.")
def list_campaigns(
    principal: Reader,
    session: SessionDep,
    page: PageDep,
    status: Annotated[JobStatus | None, Query()] = None,
    region: Annotated[NulFreeStr | None, Query(max_length=64, description="Region name.")] = None,
    owner: Annotated[int | None, Query(description="Owner's user id.")] = None,
) -> dict[str, object]:
    """Return a page of campaigns matching the filters."""
    with _service_errors():
        rows, total = results.list_campaigns(
            session,
            limit=page.limit,
            offset=page.offset,
            status=status.value if status is not None else None,
            region=region,
            owner_id=owner,
        )
    return paginated([CampaignOut.model_validate(r) for r in rows], total, page)


@router.get(
    "/campaigns/{campaign_id}",
    response_model=CampaignOut,
    summary="A campaign: inputs, status, progress and ETA.",
)
def get_campaign(campaign_id: int, principal: Reader, session: SessionDep) -> CampaignOut:
    """Return campaign ``campaign_id``."""
    return _out(session, campaign_id)


@router.delete(
    "/campaigns/{campaign_id}",
    status_code=204,
    summary="Delete a finished campaign and its files (owner or admin; 409 while active).",
)
def delete_campaign(
    campaign_id: int, principal: Writer, session: SessionDep, settings: SettingsDep
) -> Response:
    """Delete the campaign, its job, chunks and result."""
    with _service_errors():
        campaign = results.get_campaign(session, campaign_id)
        owned_or_admin(principal, campaign.owner_id)
        results.delete_campaign(session, settings, campaign_id)
    return Response(status_code=204)


@router.post(
    "/campaigns/{campaign_id}/cancel",
    response_model=CampaignOut,
    summary="Ask a queued or running campaign to stop (owner or admin; 409 when finished).",
)
def cancel_campaign(
    campaign_id: int, principal: Writer, session: SessionDep, settings: SettingsDep
) -> CampaignOut:
    """Set the cooperative cancel flag; a campaign no worker started is cancelled at once."""
    with _service_errors():
        campaign = results.get_campaign(session, campaign_id)
        owned_or_admin(principal, campaign.owner_id)
        service.cancel_campaign(session, settings, campaign_id)
    return _out(session, campaign_id)


@router.post(
    "/campaigns/{campaign_id}/variants",
    status_code=202,
    response_model=CampaignOut,
    summary="Rerun a campaign with another vehicle: same seed, dataset version and settings.",
)
def create_variant(
    campaign_id: int,
    body: VariantCreate,
    principal: Writer,
    session: SessionDep,
    settings: SettingsDep,
    idem: IdempotencyDep,
    request: Request,
) -> Response:
    """Start a variant (common random numbers: the same roads and speeds)."""
    with _service_errors():
        parent = results.get_campaign(session, campaign_id)
    # A variant simulates as much as its parent, under the limits in force now.
    check_submission(request, session, settings, principal.user.id, dict(parent.settings))
    with _service_errors(not_found=422):  # the parent exists: a missing vehicle is the body's
        campaign = service.create_variant(
            session,
            settings,
            campaign_id,
            owner_id=principal.user.id,
            vehicle_overrides=body.vehicle_overrides,
            vehicle_id=body.vehicle_id,
            name=body.name,
        )
    out = _out(session, campaign.id)
    return accepted(idem, request, out, "get_campaign", campaign_id=campaign.id)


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
    responses={200: {"content": {"application/json": {}}}},
)
def get_results(
    campaign_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Return the stored document unchanged (its float64 values as written)."""
    with _service_errors():
        content = results.result_bytes(settings, results.get_campaign(session, campaign_id))
    return Response(content, media_type="application/json")


def _disposition(filename: str) -> dict[str, str]:
    return {"Content-Disposition": f'attachment; filename="{filename}"'}


def _attachment(content: str, filename: str, media_type: str) -> Response:
    return Response(content, media_type=media_type, headers=_disposition(filename))


@router.get(
    "/campaigns/{campaign_id}/results.csv",
    summary="One row per virtual customer: index, simulated customer, damage per criterion.",
    responses={200: {"content": {"text/csv": {}}}},
)
def get_customers_csv(
    campaign_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Return the virtual customers as CSV."""
    with _service_errors():
        doc = results.result_document(settings, results.get_campaign(session, campaign_id))
    return _attachment(
        results.customers_csv(doc), f"campaign{campaign_id}_customers.csv", "text/csv"
    )


@router.get(
    "/campaigns/{campaign_id}/simulations.csv",
    summary="One row per simulated profile: s, situation, S0, θ, speed, damage per criterion.",
    responses={200: {"content": {"text/csv": {}}}},
)
def get_simulations_csv(
    campaign_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Return the simulated profiles as CSV."""
    with _service_errors():
        doc = results.result_document(settings, results.get_campaign(session, campaign_id))
    return _attachment(
        results.simulations_csv(doc), f"campaign{campaign_id}_simulations.csv", "text/csv"
    )


@router.get(
    "/campaigns/{campaign_id}/simulations",
    response_model=SimulationList,
    summary="Simulated profiles ranked by damage (drill-down to the most severe customers).",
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
        doc = results.result_document(settings, results.get_campaign(session, campaign_id))
        name, total, items = results.rank_simulations(doc, criterion, order, limit)
    return SimulationList.model_validate(
        {"criterion": name, "order": order, "total": total, "items": items}
    )


def _road(
    campaign_id: int, s: int, j: int, fmt: str, session: SessionDep, settings: SettingsDep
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
        road = results.road_file(session, settings, campaign, s, j, fmt)
    headers = _disposition(road.filename) | {
        # The draws behind the file, so a client can check it is the profile it drilled into.
        "X-Roadload-S0-m3": repr(road.s0_m3),
        "X-Roadload-Theta": repr(road.theta),
        "X-Roadload-Speed-kmh": repr(road.speed_kmh),
    }
    body = (chunk.encode() for chunk in road.chunks)
    return StreamingResponse(body, media_type=road.media_type, headers=headers)


@router.get(
    "/campaigns/{campaign_id}/simulations/{s}/situations/{j}/road.csv",
    summary="The road simulated customer s drove in situation j, regenerated, as CSV "
    "(409 unless the campaign succeeded).",
    responses={200: {"content": {"text/csv": {}}}},
)
def get_road_csv(
    campaign_id: int, s: int, j: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Regenerate the profile (``distance_m,height_m``) from the campaign's seed."""
    return _road(campaign_id, s, j, "csv", session, settings)


@router.get(
    "/campaigns/{campaign_id}/simulations/{s}/situations/{j}/road.crg",
    summary="The road simulated customer s drove in situation j, regenerated, as OpenCRG "
    "(409 unless the campaign succeeded).",
    responses={200: {"content": {"text/plain": {}}}},
)
def get_road_crg(
    campaign_id: int, s: int, j: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Regenerate the profile as an ASAM OpenCRG ASCII file for an MBS tool."""
    return _road(campaign_id, s, j, "crg", session, settings)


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
        doc = results.result_document(settings, campaign)
        name = results.check_criterion(doc, criterion)
        label = comparisons.label(campaign, str(doc["region"]))
    return plots.quantile_figure([(label, doc)], name)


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
        doc = results.result_document(settings, results.get_campaign(session, campaign_id))
        criteria = (
            [results.check_criterion(doc, criterion)]
            if criterion is not None
            else list(doc["settings"]["criteria"])
        )
    return plots.contributions_figure(doc, criteria)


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
        doc = results.result_document(settings, results.get_campaign(session, campaign_id))
        name = results.check_criterion(doc, criterion)
    return plots.convergence_figure(doc, name)


# -- comparisons --------------------------------------------------------------------------------
@router.post(
    "/comparisons",
    status_code=201,
    response_model=ComparisonOut,
    summary="Life tables of campaigns against a reference (422 if mileage, β or criteria differ).",
)
def create_comparison(
    body: ComparisonCreate,
    principal: Writer,
    session: SessionDep,
    settings: SettingsDep,
    idem: IdempotencyDep,
    request: Request,
) -> Response:
    """Compare succeeded campaigns and store the result; 409 if one has not succeeded.

    Computed here, synchronously: it counts against the user's submission rate and, while
    it computes, as one of their active jobs (429 above either limit).
    """
    with (
        comparison_slot(request, session, settings, principal.user.id),
        _service_errors(not_found=422),
    ):
        row = comparisons.create_comparison(
            session,
            settings,
            owner_id=principal.user.id,
            campaign_ids=body.campaign_ids,
            reference_campaign_id=body.reference_campaign_id,
            design_quantile=body.design_quantile,
            criterion=body.criterion,
        )
    location = _location(request, "get_comparison", comparison_id=row.id)
    return idem.respond(201, ComparisonOut.model_validate(row), location)


@router.get(
    "/comparisons", response_model=ComparisonList, summary="List comparisons, newest first."
)
def list_comparisons(
    principal: Reader,
    session: SessionDep,
    page: PageDep,
    owner: Annotated[int | None, Query(description="Owner's user id.")] = None,
) -> dict[str, object]:
    """Return a page of comparisons."""
    rows, total = comparisons.list_comparisons(
        session, limit=page.limit, offset=page.offset, owner_id=owner
    )
    return paginated([ComparisonOut.model_validate(r) for r in rows], total, page)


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


@router.get(
    "/comparisons/{comparison_id}/plots/quantile",
    response_model=Figure,
    summary="Quantile plots of the compared campaigns overlaid (fig. 6).",
)
def plot_comparison_quantile(
    comparison_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> dict[str, Any]:
    """Return one curve per campaign, in the comparison's criterion."""
    with _service_errors():
        row = comparisons.get_comparison(session, comparison_id)
        curves = comparisons.comparison_curves(session, settings, row)
    return plots.quantile_figure(curves, row.criterion, show_interval=False)


@router.get(
    "/comparisons/{comparison_id}/plots/life",
    response_model=Figure,
    summary="Mean fatigue life against the cumulative proportion of the population (fig. 7).",
)
def plot_comparison_life(
    comparison_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> dict[str, Any]:
    """Return one life curve per campaign and the target-mileage line."""
    with _service_errors():
        row = comparisons.get_comparison(session, comparison_id)
        curves = comparisons.comparison_curves(session, settings, row)
        if row.result is None:
            raise service.CampaignStateError(f"comparison {comparison_id} has no result")
    return plots.life_figure(row.result, curves)
