"""A campaign's virtual customers under ``/api/v1``: paged, streamed as CSV, or as the sidecar.

Results of up to a million virtual customers stay quick because nothing here parses the
per-customer arrays as JSON: above 100 000 customers they are memory-mapped from
``result.json.customers.bin`` (`roadload_service.campaigns.result_files.CustomerArrays`), below
they were parsed once with the result's summary. Access is that of the other result routes:
any signed-in reader (``Reader``), as for ``/campaigns/{id}/results``.

The per-customer CSV (``results.csv``) lives here too, streamed in blocks of rows: at a
million customers the whole text would be about 50 MB.
"""

from __future__ import annotations

import json
from contextlib import AbstractContextManager
from typing import Annotated, Literal
from urllib.parse import urlencode

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import FileResponse, StreamingResponse
from pydantic import BaseModel, Field

from roadload_service.api.deps import SessionDep, SettingsDep
from roadload_service.api.text import NulFreeStr
from roadload_service.auth.deps import Reader
from roadload_service.campaigns import customers, result_files, results, service
from roadload_service.jobs.http import service_errors

router = APIRouter(tags=["campaigns"])


def _errors() -> AbstractContextManager[None]:
    """Missing campaign (or sidecar) → 404, bad input → 422, no result yet → 409."""
    return service_errors(
        service.CampaignNotFoundError, service.CampaignInputError, "Invalid campaign input"
    )


class VirtualCustomerOut(BaseModel):
    """One virtual customer of a campaign's population."""

    customer: int = Field(description="Index of the virtual customer, 0..M-1.")
    simulated_customer: int = Field(description="s_c, the simulated customer it drives.")
    damage: dict[str, float] = Field(
        description="Pseudo-damage at the target mileage, per criterion."
    )
    usage_percent: dict[str, float] = Field(
        description="Usage of each life situation (key road_type:payload), %."
    )


class PageLinks(BaseModel):
    """Paths of the neighbouring pages (None at either end)."""

    next: str | None
    prev: str | None


class CustomerPage(BaseModel):
    """A page of virtual customers."""

    criterion: str = Field(description="The criterion ranking the customers (order=severity).")
    order: Literal["index", "severity"]
    total: int = Field(description="M, the number of virtual customers.")
    limit: int
    offset: int
    items: list[VirtualCustomerOut]
    links: PageLinks


def _link(request: Request, offset: int, limit: int) -> str:
    params = dict(request.query_params) | {"offset": str(offset), "limit": str(limit)}
    return f"{request.url.path}?{urlencode(params)}"


@router.get(
    "/campaigns/{campaign_id}/customers",
    response_model=CustomerPage,
    summary="A page of virtual customers: s_c, damage per criterion, usage per situation.",
)
def list_customers(
    campaign_id: int,
    principal: Reader,
    session: SessionDep,
    settings: SettingsDep,
    request: Request,
    limit: Annotated[
        int, Query(ge=1, le=customers.MAX_CUSTOMER_PAGE, description="Customers per page.")
    ] = 100,
    offset: Annotated[int, Query(ge=0, description="Customers skipped.")] = 0,
    criterion: Annotated[
        NulFreeStr | None,
        Query(max_length=64, description="Ranks order=severity. Default: the first criterion."),
    ] = None,
    order: Annotated[
        Literal["index", "severity"],
        Query(description="By customer index, or most damaging first."),
    ] = "index",
) -> dict[str, object]:
    """Return ``limit`` customers from ``offset`` (409 until the campaign has succeeded)."""
    with _errors():
        campaign = results.get_campaign(session, campaign_id)
        page = customers.customer_page(
            settings, campaign, limit=limit, offset=offset, criterion=criterion, order=order
        )
    total = int(page["total"])
    nxt = _link(request, offset + limit, limit) if offset + limit < total else None
    prev = _link(request, max(offset - limit, 0), limit) if offset > 0 else None
    return page | {"links": {"next": nxt, "prev": prev}}


@router.get(
    "/campaigns/{campaign_id}/results.csv",
    summary="One row per virtual customer: index, simulated customer, damage per criterion.",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/csv": {}}}},
)
def stream_customers_csv(
    campaign_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> StreamingResponse:
    """Stream the virtual customers as CSV, a block of rows at a time."""
    with _errors():
        campaign = results.get_campaign(session, campaign_id)
        doc = result_files.result_document(settings, campaign)
        # Mapped (or parsed) now: a missing or damaged sidecar is a problem, not a cut file.
        result_files.customer_arrays(settings, campaign)
    # The rows come from the arrays alone: give the connection back before a long stream.
    session.close()
    body = (block.encode() for block in customers.iter_customers_csv(doc))
    headers = {"Content-Disposition": f'attachment; filename="campaign{campaign_id}_customers.csv"'}
    return StreamingResponse(body, media_type="text/csv", headers=headers)


@router.get(
    "/campaigns/{campaign_id}/result.json.customers.bin",
    summary="The result's binary sidecar of per-customer arrays (404 when they are inline).",
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}},
)
def get_customers_sidecar(
    campaign_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> FileResponse:
    """Stream the sidecar as stored.

    Saved as ``result.json.customers.bin`` beside ``/results`` saved as ``result.json``,
    `roadload.CampaignResult.load` reads the pair (result.json names the sidecar, its size and
    SHA-256).
    """
    with _errors():
        path = result_files.result_sidecar(settings, results.get_campaign(session, campaign_id))
    return FileResponse(
        path,
        media_type="application/octet-stream",
        filename=f"campaign{campaign_id}_result.json.customers.bin",
    )


@router.get(
    "/campaigns/{campaign_id}/result.json.spectra.bin",
    summary="The result's binary sidecar of range spectra, one per profile and criterion "
    "(404 for a result without spectra).",
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}},
)
def get_spectra_sidecar(
    campaign_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> FileResponse:
    """Stream the spectra sidecar as stored.

    Saved as ``result.json.spectra.bin`` beside ``/results`` saved as ``result.json``, it
    gives `roadload.CampaignResult.load` the spectra (result.json's ``spectra`` names the
    file, its size, SHA-256 and bins) that ``roadload schedule`` needs.
    """
    with _errors():
        path = result_files.spectra_sidecar(settings, results.get_campaign(session, campaign_id))
    return FileResponse(
        path,
        media_type="application/octet-stream",
        filename=f"campaign{campaign_id}_result.json.spectra.bin",
    )


@router.get(
    "/campaigns/{campaign_id}/summary",
    summary="The result without its per-customer arrays: settings, quantiles, intervals, "
    "contributions, convergence, simulations (409 until done).",
    responses={200: {"content": {"application/json": {}}}},
)
def get_summary(
    campaign_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Return result.json without its per-customer members.

    ``customers``, ``customer_simulation``, ``customer_assignment`` and
    ``customer_usage_percent`` are left out: the dashboard's result page needs the rest, and
    the customers are paged (``/customers``).
    """
    with _errors():
        doc = result_files.result_document(settings, results.get_campaign(session, campaign_id))
    # dict(doc): a ResultDocument iterates over its summary members only.
    return Response(json.dumps(dict(doc), allow_nan=False), media_type="application/json")
