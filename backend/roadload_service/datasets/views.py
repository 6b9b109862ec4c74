"""Regions and their immutable dataset versions: read, create, compare, export, import.

Reading is open to every signed-in user; every write is an admin's and creates a new version
(versions are never changed), recorded in the audit log.
"""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query, Request, Response
from fastapi.responses import JSONResponse, PlainTextResponse
from starlette.concurrency import run_in_threadpool

from roadload import DatasetError
from roadload_service.api.bodies import read_text
from roadload_service.api.deps import PageDep, SessionDep, SettingsDep, paginated
from roadload_service.api.errors import ProblemError
from roadload_service.api.idempotency import fingerprint_of
from roadload_service.api.text import NulFreeStr, require_nul_free
from roadload_service.auth.contexts import AdminSubmission, ReaderListing
from roadload_service.auth.deps import Admin, DeferredIdempotencyDep, Reader
from roadload_service.datasets import catalog, formats
from roadload_service.datasets.models import DatasetVersion, Region
from roadload_service.datasets.schemas import (
    FieldChangeOut,
    RegionCreate,
    RegionList,
    RegionOut,
    VersionCreate,
    VersionDetail,
    VersionDiff,
    VersionExport,
    VersionList,
    VersionOut,
)
from roadload_service.datasets.service import (
    NotFoundError,
    SurveyFileError,
    VersionConflictError,
    diff_versions,
    version_document,
)

router = APIRouter(prefix="/regions", tags=["datasets"])

# Dataset bodies (even with 2000 survey rows) are far below this; the cap only stops abuse.
MAX_DATASET_BODY = 32 * 1024 * 1024

CSV_TABLES_DOC = (
    "Tables CSV, one row per road type: `"
    + ",".join(formats.TABLE_COLUMNS)
    + "` (S0 in m³, speed km/h, usage percent per payload; `surveyed_customers` repeated on "
    "every row)."
)
CSV_SURVEY_DOC = (
    "Survey CSV: header `"
    + ",".join(formats.SURVEY_COLUMNS)
    + "`, then one row per respondent, percent of mileage per situation, summing to 100."
)


def _region_out(region: Region, latest: int | None) -> RegionOut:
    return RegionOut(
        id=region.id,
        name=region.name,
        description=region.description,
        created_at=region.created_at,
        latest_version=latest,
    )


def _version_location(request: Request, version: DatasetVersion) -> str:
    return str(
        request.url_for("get_version", region_id=version.region_id, number=version.number).path
    )


def _not_found(exc: NotFoundError) -> ProblemError:
    return ProblemError(404, str(exc))


def _invalid_dataset(exc: DatasetError | formats.CsvFormatError) -> ProblemError:
    return ProblemError(422, str(exc), title="Invalid dataset")


def _survey_unreadable(exc: SurveyFileError) -> ProblemError:
    # The stored file is the server's responsibility; the message names the version, not paths
    # a client could not act on.
    return ProblemError(500, "the version's survey file is missing or altered; tell an admin")


def _region(session: SessionDep, region_id: int) -> Region:
    try:
        return catalog.region_by_id(session, region_id)
    except NotFoundError as exc:
        raise _not_found(exc) from exc


def _version(session: SessionDep, region_id: int, number: int) -> DatasetVersion:
    try:
        return catalog.version_by_number(session, region_id, number)
    except NotFoundError as exc:
        raise _not_found(exc) from exc


def _read_version(
    region_id: int, number: int, principal: Reader, session: SessionDep
) -> DatasetVersion:
    """Version ``number`` of region ``region_id`` for a reader: what its read routes show."""
    return _version(session, region_id, number)


VersionDep = Annotated[DatasetVersion, Depends(_read_version)]


@router.get("", response_model=RegionList, summary="List regions with their latest version.")
def list_regions(principal: Reader, session: SessionDep, page: PageDep) -> dict[str, Any]:
    """Return a page of regions ordered by name."""
    rows, total = catalog.list_regions(session, limit=page.limit, offset=page.offset)
    latest = catalog.latest_numbers(session, [r.id for r in rows])
    return paginated([_region_out(r, latest.get(r.id)) for r in rows], total, page)


@router.post(
    "",
    status_code=201,
    response_model=RegionOut,
    summary="Create a region with its first dataset version (admin).",
    responses={409: {"description": "Name taken."}, 422: {"description": "Invalid dataset."}},
)
def create_region(body: RegionCreate, sub: AdminSubmission) -> Response:
    """Validate the dataset, then store the region and version 1 together (or nothing)."""
    try:
        # The body's other fields (name, description, reason, source) are the service's
        # arguments of the same names.
        region, _ = catalog.create_region_with_version(
            sub.session,
            data=body.dataset,
            actor_id=sub.user_id,
            data_dir=sub.settings.data_dir,
            **body.model_dump(exclude={"dataset"}),
        )
    except catalog.RegionExistsError as exc:
        raise ProblemError(409, str(exc)) from exc
    except DatasetError as exc:
        raise _invalid_dataset(exc) from exc
    return sub.respond(201, _region_out(region, 1), "get_region", region_id=region.id)


@router.get("/{region_id}", response_model=RegionOut, summary="One region.")
def get_region(region_id: int, principal: Reader, session: SessionDep) -> RegionOut:
    """Return region ``region_id``."""
    region = _region(session, region_id)
    return _region_out(region, catalog.latest_numbers(session, [region.id]).get(region.id))


@router.get(
    "/{region_id}/versions",
    response_model=VersionList,
    summary="A region's versions, newest first.",
)
def list_versions(region_id: int, listing: ReaderListing) -> dict[str, Any]:
    """Return a page of versions."""
    try:
        out = VersionOut.model_validate
        return listing.answer(catalog.list_versions, out, region_id=region_id)
    except NotFoundError as exc:
        raise _not_found(exc) from exc


def _store(
    session: SessionDep,
    settings: SettingsDep,
    principal: Admin,
    region: Region,
    data: dict[str, Any],
    *,
    reason: str,
    source: str,
    via: str,
) -> DatasetVersion:
    try:
        return catalog.add_version(
            session,
            region,
            data,
            reason=reason,
            source=source,
            actor_id=principal.user.id,
            data_dir=settings.data_dir,
            via=via,
        )
    except DatasetError as exc:
        raise _invalid_dataset(exc) from exc
    except VersionConflictError as exc:
        raise ProblemError(409, f"{exc}; retry") from exc


@router.post(
    "/{region_id}/versions",
    status_code=201,
    response_model=VersionOut,
    summary="Create the region's next dataset version (admin).",
    description=(
        "Validates the dataset (usage sums to 100 % within 0.1, positive means, ...); an "
        "invalid one is a 422 naming the problem and nothing is stored."
    ),
)
def create_version(region_id: int, body: VersionCreate, sub: AdminSubmission) -> Response:
    """Store a new version numbered one above the latest."""
    region = _region(sub.session, region_id)
    version = _store(
        sub.session,
        sub.settings,
        sub.principal,
        region,
        body.dataset,
        reason=body.reason,
        source=body.source,
        via="api",
    )
    return sub.idem.respond(
        201, VersionOut.model_validate(version), _version_location(sub.request, version)
    )


@router.get(
    "/{region_id}/versions/{number}",
    response_model=VersionDetail,
    summary="One version with its tables.",
)
def get_version(version: VersionDep) -> VersionDetail:
    """Return version ``number`` of the region (metadata and tables, no survey rows)."""
    return VersionDetail(
        **VersionOut.model_validate(version).model_dump(), dataset=version_document(version)
    )


@router.get(
    "/{region_id}/versions/{a}/diff/{b}",
    response_model=VersionDiff,
    summary="The fields that differ between two versions of a region.",
)
def diff(region_id: int, a: int, b: int, principal: Reader, session: SessionDep) -> VersionDiff:
    """List changes from version ``a`` to ``b`` by dotted field path (empty when equal)."""
    old, new = _version(session, region_id, a), _version(session, region_id, b)
    return VersionDiff(
        region_id=region_id,
        from_number=a,
        to_number=b,
        changes=[
            FieldChangeOut(field=c.field, old=c.old, new=c.new) for c in diff_versions(old, new)
        ],
    )


@router.get(
    "/{region_id}/versions/{number}/export",
    summary="Export a version as JSON (everything) or CSV (the tables).",
    description=(
        "`format=json`: `{region, number, reason, source, created_at, dataset}` with the "
        "dataset in the reference_campaign.json layout, survey rows included; the import "
        "endpoint accepts it back. `format=csv`: " + CSV_TABLES_DOC
    ),
    responses={
        200: {
            "content": {
                "application/json": {"schema": VersionExport.model_json_schema()},
                "text/csv": {"schema": {"type": "string"}},
            }
        }
    },
)
def export_version(
    version: VersionDep,
    settings: SettingsDep,
    format: Annotated[Literal["json", "csv"], Query()] = "json",
) -> Response:
    """Return the version in the requested format, as a download."""
    filename = f"region-{version.region.name}-v{version.number}"
    if format == "csv":
        return PlainTextResponse(
            formats.tables_to_csv(version_document(version)),
            media_type="text/csv; charset=utf-8",
            headers={"Content-Disposition": f'attachment; filename="{filename}.csv"'},
        )
    try:
        doc = catalog.full_document(version, settings.data_dir)
    except SurveyFileError as exc:
        raise _survey_unreadable(exc) from exc
    export = VersionExport(
        region=version.region.name,
        number=version.number,
        reason=version.reason,
        source=version.source,
        created_at=version.created_at,
        dataset=doc,
    )
    return JSONResponse(
        json.loads(export.model_dump_json()),
        headers={"Content-Disposition": f'attachment; filename="{filename}.json"'},
    )


@router.post(
    "/{region_id}/versions/import",
    status_code=201,
    response_model=VersionOut,
    summary="Import a new version from an export, JSON or CSV (admin).",
    description=(
        "`format=json`: the body of a JSON export (or just `{dataset: {...}}`); its `source` is "
        "kept. `format=csv`: " + CSV_TABLES_DOC + " A CSV import replaces the tables and "
        "keeps the latest version's survey rows. Invalid data: 422, nothing stored."
    ),
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": VersionExport.model_json_schema()},
                "text/csv": {"schema": {"type": "string"}},
            },
        }
    },
)
async def import_version(
    region_id: int,
    request: Request,
    principal: Admin,
    session: SessionDep,
    settings: SettingsDep,
    idem: DeferredIdempotencyDep,
    reason: Annotated[NulFreeStr, Query(min_length=1, max_length=10_000)],
    format: Annotated[Literal["json", "csv"], Query()] = "json",
) -> Response:
    """Parse the body, then store it as the region's next version."""
    text = await read_text(request, MAX_DATASET_BODY)
    replay = idem.begin(fingerprint_of(format, reason, text))
    if replay is not None:
        return replay
    region = _region(session, region_id)
    source = ""
    try:
        if format == "csv":
            # In a worker thread: a body of up to 32 MB is not parsed on the event loop.
            data = await run_in_threadpool(formats.tables_from_csv, text)
            latest = catalog.latest_version(session, region.id)
            rows = catalog.full_document(latest, settings.data_dir).get("survey_rows")
            if rows is not None:
                data["survey_rows"] = rows
            source = latest.source
        else:
            try:
                parsed = json.loads(text)
            except ValueError as exc:
                raise ProblemError(422, f"body: invalid JSON ({exc})") from exc
            if not isinstance(parsed, dict) or not isinstance(parsed.get("dataset"), dict):
                raise ProblemError(422, "body.dataset: required, an object")
            # Parsed here, not by a schema: the NUL rule of every JSON body is applied here.
            require_nul_free(parsed, "body")
            data = parsed["dataset"]
            source = str(parsed.get("source") or "")
    except formats.CsvFormatError as exc:
        raise _invalid_dataset(exc) from exc
    except NotFoundError as exc:
        raise _not_found(exc) from exc
    except SurveyFileError as exc:
        raise _survey_unreadable(exc) from exc
    version = _store(
        session,
        settings,
        principal,
        region,
        data,
        reason=reason,
        source=source,
        via=f"import-{format}",
    )
    return idem.respond(
        201, VersionOut.model_validate(version), _version_location(request, version)
    )


@router.get(
    "/{region_id}/versions/{number}/survey",
    summary="Download a version's survey rows as CSV.",
    description=CSV_SURVEY_DOC + " 404 when the version has no survey rows.",
    responses={200: {"content": {"text/csv": {"schema": {"type": "string"}}}}},
    response_class=PlainTextResponse,
)
def download_survey(version: VersionDep, settings: SettingsDep) -> Response:
    """Return the survey rows, one respondent per line."""
    if version.survey_path is None:
        raise ProblemError(404, f"version {version.number} has no survey rows")
    try:
        rows = catalog.full_document(version, settings.data_dir)["survey_rows"]
    except SurveyFileError as exc:
        raise _survey_unreadable(exc) from exc
    name = f"region-{version.region.name}-v{version.number}-survey.csv"
    return PlainTextResponse(
        formats.survey_to_csv(rows),
        media_type="text/csv; charset=utf-8",
        headers={"Content-Disposition": f'attachment; filename="{name}"'},
    )


@router.post(
    "/{region_id}/survey",
    status_code=201,
    response_model=VersionOut,
    summary="Upload survey rows as CSV, creating a new version (admin).",
    description=(
        CSV_SURVEY_DOC + " The new version keeps the latest version's tables; "
        "`surveyed_customers` defaults to the number of rows. Invalid rows, or more than "
        "`max_survey_rows` of them (counted before any is parsed): 422, nothing stored."
    ),
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"text/csv": {"schema": {"type": "string"}}},
        }
    },
)
async def upload_survey(
    region_id: int,
    request: Request,
    principal: Admin,
    session: SessionDep,
    settings: SettingsDep,
    idem: DeferredIdempotencyDep,
    reason: Annotated[NulFreeStr, Query(min_length=1, max_length=10_000)],
    surveyed_customers: Annotated[int | None, Query(ge=1)] = None,
) -> Response:
    """Parse the CSV and store the latest tables with these survey rows as a new version."""
    text = await read_text(request, MAX_DATASET_BODY)
    replay = idem.begin(fingerprint_of(reason, str(surveyed_customers), text))
    if replay is not None:
        return replay
    region = _region(session, region_id)
    try:
        rows = await run_in_threadpool(formats.survey_from_csv, text, settings.max_survey_rows)
        latest = catalog.latest_version(session, region.id)
    except formats.CsvFormatError as exc:
        raise _invalid_dataset(exc) from exc
    except NotFoundError as exc:
        raise _not_found(exc) from exc
    data = version_document(latest)
    data["survey_rows"] = rows
    data["surveyed_customers"] = surveyed_customers or len(rows)
    version = _store(
        session,
        settings,
        principal,
        region,
        data,
        reason=reason,
        source=latest.source,
        via="survey-csv",
    )
    return idem.respond(
        201, VersionOut.model_validate(version), _version_location(request, version)
    )
