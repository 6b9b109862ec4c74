"""Measurement uploads (streamed, capped, hashed), listing and deletion. Parsing comes later."""

from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from pydantic import ValidationError
from starlette.requests import ClientDisconnect

from roadload_service.api.bodies import declared_length
from roadload_service.api.deps import (
    PageDep,
    Reader,
    SessionDep,
    SettingsDep,
    Writer,
    owned_or_admin,
    paginated,
)
from roadload_service.api.errors import ProblemError, validation_errors
from roadload_service.api.idempotency import DeferredIdempotencyDep, fingerprint_of
from roadload_service.measurements import service, storage
from roadload_service.measurements.schemas import (
    MeasurementList,
    MeasurementMetadata,
    MeasurementOut,
)

router = APIRouter(prefix="/measurements", tags=["measurements"])

_UPLOAD_SCHEMA = {
    "type": "object",
    "required": ["file"],
    "properties": {
        "file": {
            "type": "string",
            "format": "binary",
            "description": "The recording: .csv, .mf4 or .mdf.",
        },
        "metadata": {
            "type": "string",
            "description": "JSON: " + json.dumps(MeasurementMetadata.model_json_schema()),
        },
    },
}


def _metadata(fields: dict[str, str]) -> MeasurementMetadata:
    raw = fields.get("metadata", "{}")
    try:
        return MeasurementMetadata.model_validate_json(raw or "{}")
    except ValidationError as exc:
        errors = validation_errors(
            [{**e, "loc": ("metadata", *e["loc"])} for e in exc.errors(include_input=False)]
        )
        detail = "; ".join(f"{e['loc']}: {e['msg']}" for e in errors)
        raise ProblemError(422, detail, title="Validation failed", errors=errors) from exc


@router.post(
    "",
    status_code=201,
    response_model=MeasurementOut,
    summary="Upload a measurement file (engineer): multipart `file` + JSON `metadata`.",
    description=(
        "The file is streamed to the data directory and hashed (SHA-256) on the way; above "
        "`max_upload_bytes` the upload is refused with 413, with or without Content-Length. "
        "Only .csv, .mf4 and .mdf are accepted (422 otherwise). The measurement exists only "
        "once the file is complete and on disk: a failed or aborted upload leaves nothing. "
        "The file is not parsed yet."
    ),
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"multipart/form-data": {"schema": _UPLOAD_SCHEMA}},
        }
    },
    responses={413: {"description": "Too large."}, 415: {"description": "Not multipart."}},
)
async def upload_measurement(
    request: Request,
    principal: Writer,
    session: SessionDep,
    settings: SettingsDep,
    idem: DeferredIdempotencyDep,
) -> Response:
    """Stream, check and store the upload, then commit its row."""
    limit = settings.max_upload_bytes
    # An announced oversize body is refused before a byte of it is read.
    declared_length(request, limit + storage.FORM_OVERHEAD_BYTES)
    directory = settings.data_dir / storage.MEASUREMENT_DIR
    try:
        upload = await storage.receive_upload(
            request.stream(), request.headers.get("content-type"), directory=directory, limit=limit
        )
    except storage.UploadTooLargeError as exc:
        raise ProblemError(413, str(exc), limit=exc.limit) from exc
    except storage.UploadError as exc:
        raise ProblemError(exc.status, str(exc)) from exc
    except ClientDisconnect as exc:
        # Nobody will read this answer; the point is that nothing was stored.
        raise ProblemError(400, "the client disconnected during the upload") from exc
    try:
        metadata = _metadata(upload.fields)
        replay = idem.begin(
            fingerprint_of(upload.sha256, upload.original_filename, metadata.model_dump_json())
        )
        if replay is not None:
            storage.discard(upload.path)
            return replay
        try:
            region_id = service.resolve_region(session, metadata.region)
        except service.NotFoundError as exc:
            raise ProblemError(422, str(exc)) from exc
        measurement = service.store_measurement(
            session,
            upload,
            metadata,
            region_id=region_id,
            owner_id=principal.user.id,
            data_dir=settings.data_dir,
        )
    except BaseException:
        storage.discard(upload.path)
        raise
    location = str(request.url_for("get_measurement", measurement_id=measurement.id).path)
    return idem.respond(201, MeasurementOut.model_validate(measurement), location)


@router.get("", response_model=MeasurementList, summary="List measurements, newest first.")
def list_measurements(
    principal: Reader,
    session: SessionDep,
    page: PageDep,
    owner_id: Annotated[int | None, Query(description="Only this owner's uploads.")] = None,
) -> dict[str, Any]:
    """Return a page of measurements."""
    rows, total = service.list_measurements(
        session, owner_id=owner_id, limit=page.limit, offset=page.offset
    )
    return paginated([MeasurementOut.model_validate(m) for m in rows], total, page)


def _get(session: SessionDep, measurement_id: int) -> Any:
    try:
        return service.get_measurement(session, measurement_id)
    except service.NotFoundError as exc:
        raise ProblemError(404, str(exc)) from exc


@router.get("/{measurement_id}", response_model=MeasurementOut, summary="One measurement.")
def get_measurement(measurement_id: int, principal: Reader, session: SessionDep) -> MeasurementOut:
    """Return measurement ``measurement_id``."""
    return MeasurementOut.model_validate(_get(session, measurement_id))


@router.delete(
    "/{measurement_id}",
    status_code=204,
    summary="Delete a measurement and its file (its owner, or an admin).",
)
def delete_measurement(
    measurement_id: int, principal: Writer, session: SessionDep, settings: SettingsDep
) -> Response:
    """Remove the row, then the file."""
    measurement = _get(session, measurement_id)
    owned_or_admin(principal, measurement.owner_id)
    service.delete_measurement(
        session, measurement, actor_id=principal.user.id, data_dir=settings.data_dir
    )
    return Response(status_code=204)
