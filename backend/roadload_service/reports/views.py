"""Report downloads under ``/api/v1``: a self-contained HTML report and a zip of its tables' CSVs.

``GET /campaigns/{id}/report.html``, ``/comparisons/{id}/report.html``,
``/studies/{id}/report.html``, ``/schedules/{id}/report.html``, and ``…/tables.zip`` beside
each (one ``<table>.csv`` per table of the report, numbers unrounded). Readers may download
them, as they may read the resource's results and plots; a missing resource is a 404, one
without a result (not succeeded) a 409.
"""

# No ``from __future__ import annotations``: `add_report_routes` builds its endpoints in a
# function, and FastAPI must see their parameter annotations as objects, not as strings naming
# the function's locals.

from collections.abc import Callable
from typing import Annotated, Any

from fastapi import APIRouter, Path, Response
from sqlalchemy.orm import Session

from roadload_service.api.deps import SessionDep, SettingsDep
from roadload_service.auth.deps import Reader
from roadload_service.campaigns import service as campaigns
from roadload_service.jobs.http import kind_errors
from roadload_service.reports import content
from roadload_service.reports.document import Report, report_html, tables_zip
from roadload_service.schedules import service as schedules
from roadload_service.settings import Settings
from roadload_service.studies import service as studies

router = APIRouter(tags=["reports"])

_campaign_errors = kind_errors(
    campaigns.CampaignNotFoundError, campaigns.CampaignInputError, "Invalid campaign input"
)
_study_errors = kind_errors(
    studies.StudyNotFoundError, studies.StudyInputError, "Invalid study input"
)
_schedule_errors = kind_errors(
    schedules.ScheduleNotFoundError, schedules.ScheduleInputError, "Invalid schedule input"
)

HTML: dict[int | str, dict[str, Any]] = {
    200: {"content": {"text/html": {}}, "description": "The report, as an attachment."}
}
ZIP: dict[int | str, dict[str, Any]] = {
    200: {"content": {"application/zip": {}}, "description": "One CSV per table."}
}


def _attachment(body: str | bytes, filename: str, media_type: str) -> Response:
    return Response(
        body,
        media_type=media_type,
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


def _html(report: Report) -> Response:
    return _attachment(report_html(report), f"{report.filename_stem}.html", "text/html")


def _zip(report: Report) -> Response:
    stem = report.filename_stem.removesuffix("_report")
    return _attachment(tables_zip(report), f"{stem}_tables.zip", "application/zip")


def add_report_routes(
    path: str,
    noun: str,
    errors: Callable[[], Any],
    build: Callable[[Session, Settings, int], Report],
    html_summary: str,
    html_doc: str,
) -> None:
    """Declare ``GET <path>/report.html`` and ``GET <path>/tables.zip`` of one kind.

    ``path`` ends with the kind's id parameter ``{<noun>_id}``; the id is read under that name
    (an alias), so the OpenAPI document and the role table name it as the kind's own routes do.
    """
    # Evaluated when the route is declared (this module has no postponed annotations): the
    # alias names the path parameter as the kind's own routes do.
    ident = Annotated[int, Path(alias=f"{noun}_id")]

    def report(
        item_id: ident, principal: Reader, session: SessionDep, settings: SettingsDep
    ) -> Response:
        with errors():
            return _html(build(session, settings, item_id))

    def tables(
        item_id: ident, principal: Reader, session: SessionDep, settings: SettingsDep
    ) -> Response:
        with errors():
            return _zip(build(session, settings, item_id))

    router.add_api_route(
        f"{path}/report.html",
        report,
        methods=["GET"],
        name=f"{noun}_report",
        summary=html_summary,
        description=html_doc,
        response_class=Response,
        responses=HTML,
    )
    router.add_api_route(
        f"{path}/tables.zip",
        tables,
        methods=["GET"],
        name=f"{noun}_tables",
        summary=f"Every table of the {noun}'s report as CSV, zipped.",
        description=f"Return the CSVs of the {noun} report's tables, numbers unrounded.",
        response_class=Response,
        responses=ZIP,
    )


add_report_routes(
    "/campaigns/{campaign_id}",
    "campaign",
    _campaign_errors,
    content.campaign_report,
    "A campaign's report: one HTML file (figures inline, prints to A4 pages).",
    "Return the report of a succeeded campaign (409 before).",
)
add_report_routes(
    "/comparisons/{comparison_id}",
    "comparison",
    _campaign_errors,
    content.comparison_report,
    "A comparison's report: life tables, ratios to the reference, curves, settings.",
    "Return the report of a comparison.",
)
add_report_routes(
    "/studies/{study_id}",
    "study",
    _study_errors,
    content.study_report,
    "A study's report: variants, ratios to the baseline, tornado, curves, settings.",
    "Return the report of a succeeded study (409 before).",
)
add_report_routes(
    "/schedules/{schedule_id}",
    "schedule",
    _schedule_errors,
    content.schedule_report,
    "A schedule's report: events and laps, damage ratios, load spectra, settings.",
    "Return the report of a succeeded proving-ground schedule (409 before).",
)
