"""Report downloads under ``/api/v1``: a self-contained HTML report and a zip of its tables' CSVs.

``GET /campaigns/{id}/report.html``, ``/comparisons/{id}/report.html``,
``/studies/{id}/report.html``, and ``…/tables.zip`` beside each (one ``<table>.csv`` per table
of the report, numbers unrounded). Readers may download them, as they may read the resource's
results and plots; a missing resource is a 404, one without a result (not succeeded) a 409.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import APIRouter, Response
from sqlalchemy.orm import Session

from roadload_service.api.deps import SessionDep, SettingsDep
from roadload_service.auth.deps import Reader
from roadload_service.campaigns import service as campaigns
from roadload_service.jobs.http import kind_errors
from roadload_service.reports import content
from roadload_service.reports.document import Report, report_html, tables_zip
from roadload_service.settings import Settings
from roadload_service.studies import service as studies

router = APIRouter(tags=["reports"])

_campaign_errors = kind_errors(
    campaigns.CampaignNotFoundError, campaigns.CampaignInputError, "Invalid campaign input"
)
_study_errors = kind_errors(
    studies.StudyNotFoundError, studies.StudyInputError, "Invalid study input"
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


def _build(
    errors: Callable[[], Any],
    build: Callable[[Session, Settings, int], Report],
    session: Session,
    settings: Settings,
    ident: int,
) -> Report:
    with errors():
        return build(session, settings, ident)


@router.get(
    "/campaigns/{campaign_id}/report.html",
    summary="A campaign's report: one HTML file (figures inline, prints to A4 pages).",
    response_class=Response,
    responses=HTML,
)
def campaign_report(
    campaign_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Return the report of a succeeded campaign (409 before)."""
    return _html(_build(_campaign_errors, content.campaign_report, session, settings, campaign_id))


@router.get(
    "/campaigns/{campaign_id}/tables.zip",
    summary="Every table of the campaign's report as CSV, zipped.",
    response_class=Response,
    responses=ZIP,
)
def campaign_tables(
    campaign_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Return the CSVs of the campaign report's tables."""
    return _zip(_build(_campaign_errors, content.campaign_report, session, settings, campaign_id))


@router.get(
    "/comparisons/{comparison_id}/report.html",
    summary="A comparison's report: life tables, ratios to the reference, curves, settings.",
    response_class=Response,
    responses=HTML,
)
def comparison_report(
    comparison_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Return the report of a comparison."""
    report = _build(_campaign_errors, content.comparison_report, session, settings, comparison_id)
    return _html(report)


@router.get(
    "/comparisons/{comparison_id}/tables.zip",
    summary="Every table of the comparison's report as CSV, zipped.",
    response_class=Response,
    responses=ZIP,
)
def comparison_tables(
    comparison_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Return the CSVs of the comparison report's tables."""
    report = _build(_campaign_errors, content.comparison_report, session, settings, comparison_id)
    return _zip(report)


@router.get(
    "/studies/{study_id}/report.html",
    summary="A study's report: variants, ratios to the baseline, tornado, curves, settings.",
    response_class=Response,
    responses=HTML,
)
def study_report(
    study_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Return the report of a succeeded study (409 before)."""
    return _html(_build(_study_errors, content.study_report, session, settings, study_id))


@router.get(
    "/studies/{study_id}/tables.zip",
    summary="Every table of the study's report as CSV, zipped.",
    response_class=Response,
    responses=ZIP,
)
def study_tables(
    study_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> Response:
    """Return the CSVs of the study report's tables."""
    return _zip(_build(_study_errors, content.study_report, session, settings, study_id))
