"""Measurement uploads (streamed, capped, hashed, parsed), listing, channel maps, deletion."""

from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from pydantic import ValidationError
from starlette.requests import ClientDisconnect

from roadload import MeasurementError
from roadload_service.api.bodies import declared_length
from roadload_service.api.deps import SessionDep, SettingsDep
from roadload_service.api.errors import ProblemError, validation_errors
from roadload_service.api.idempotency import fingerprint_of
from roadload_service.auth.contexts import ReaderListing
from roadload_service.auth.deps import DeferredIdempotencyDep, Reader, Writer, owned_or_admin
from roadload_service.measurements import parsing, plots, sandbox, service, storage
from roadload_service.measurements.metadata import MeasurementMetadata
from roadload_service.measurements.schemas import (
    MeasurementList,
    MeasurementOut,
    MeasurementPatch,
)
from roadload_service.settings import Settings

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


def _check_size(summary: dict[str, Any], settings: Settings) -> None:
    """Refuse (422) a recording with more samples or channels than this service takes."""
    samples, channels = int(summary["n_samples"]), len(summary["channels"])
    if samples > settings.max_measurement_samples:
        raise ProblemError(
            422,
            f"the recording has {samples} samples; this service takes at most "
            f"{settings.max_measurement_samples} per measurement",
            title="Measurement too large",
            samples=samples,
            limit=settings.max_measurement_samples,
        )
    if channels > settings.max_measurement_channels:
        raise ProblemError(
            422,
            f"the recording has {channels} channels; this service takes at most "
            f"{settings.max_measurement_channels} per measurement",
            title="Measurement too large",
            channels=channels,
            limit=settings.max_measurement_channels,
        )


def parse_limits(settings: Settings) -> sandbox.ParseLimits:
    """Return what one upload's parser process may use, from the settings."""
    return sandbox.ParseLimits(
        timeout_s=settings.parse_timeout_s,
        memory_bytes=settings.parse_memory_bytes,
        max_samples=settings.max_measurement_samples,
        max_channels=settings.max_measurement_channels,
        concurrency=settings.parse_concurrency,
    )


def _refused(exc: sandbox.ParseRefusedError, filename: str) -> ProblemError:
    """Return the parser child's refusal as a problem naming the client's file."""
    detail = exc.detail
    if exc.title == "Unreadable measurement":
        detail = parsing.message(MeasurementError(detail), filename)
    return ProblemError(exc.status, detail, title=exc.title, headers=exc.headers, **exc.extra)


async def _parse(
    upload: storage.StoredUpload, metadata: MeasurementMetadata, settings: Settings
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any] | None]:
    """Read the received file; return its summary, read options and checked channel map.

    The file is read by a bounded child process (`roadload_service.measurements.sandbox`),
    which checks the sample and channel counts on the file's metadata before decoding it; the
    request awaits it on the event loop, holding no thread. It runs before any database work
    of the request, so no transaction (nor SQLite's write lock) is held while a file is read.
    """
    file_format = metadata.format or storage.FORMATS[upload.extension]
    options = parsing.read_options(metadata)
    try:
        summary = await sandbox.get_pool().parse(
            upload.path, file_format, options, parse_limits(settings)
        )
    except sandbox.ParseRefusedError as exc:
        raise _refused(exc, upload.original_filename) from exc
    if "csv" in summary:
        # What the row stores is what was used, guessed or given: the estimation re-reads the
        # file with it.
        options = {**options, **{k: summary["csv"][k] for k in ("delimiter", "decimal")}}
    cmap = None
    if metadata.channel_map is not None:
        try:
            cmap = parsing.check_channel_map(metadata.channel_map, summary)
        except MeasurementError as exc:
            raise ProblemError(422, str(exc), title="Invalid channel map") from exc
    return summary, options, cmap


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
        "The file is then read with the core readers (CSV options from the metadata): an "
        "unreadable file, or a `channel_map` that does not fit it, is a 422 naming the "
        "problem, and nothing is stored. The file is read by a separate process with limits "
        "on memory (413 past it), CPU and wall-clock time (422); its samples and channels are "
        "counted from the file's metadata before anything is decoded. The answer lists the "
        "detected channels, their units, the sample rate and the duration."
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
        summary, options, cmap = await _parse(upload, metadata, settings)
        _check_size(summary, settings)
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
            summary=summary,
            read_options=options,
            channel_map=cmap,
        )
    except BaseException:
        storage.discard(upload.path)
        raise
    location = str(request.url_for("get_measurement", measurement_id=measurement.id).path)
    return idem.respond(201, MeasurementOut.model_validate(measurement), location)


OwnUploads = Annotated[int | None, Query(description="Only this owner's uploads.")]


@router.get("", response_model=MeasurementList, summary="List measurements, newest first.")
def list_measurements(listing: ReaderListing, owner_id: OwnUploads = None) -> dict[str, Any]:
    """Return a page of measurements."""
    out = MeasurementOut.model_validate
    return listing.answer(service.list_measurements, out, owner_id=owner_id)


def _get(session: SessionDep, measurement_id: int) -> Any:
    try:
        return service.get_measurement(session, measurement_id)
    except service.NotFoundError as exc:
        raise ProblemError(404, str(exc)) from exc


def _get_source(session: SessionDep, measurement_id: int) -> Any:
    """Return the recording a map is copied from; its absence is the request's fault (422)."""
    try:
        return service.get_measurement(session, measurement_id)
    except service.NotFoundError as exc:
        raise ProblemError(422, f"no recording #{measurement_id} to copy a map from") from exc


@router.get("/{measurement_id}", response_model=MeasurementOut, summary="One measurement.")
def get_measurement(measurement_id: int, principal: Reader, session: SessionDep) -> MeasurementOut:
    """Return measurement ``measurement_id``."""
    return MeasurementOut.model_validate(_get(session, measurement_id))


@router.get(
    "/{measurement_id}/plots/raw",
    summary="Plotly figure of the recording's raw channels (file units, thinned).",
    description=(
        "One panel per channel on a shared time axis, in the units the file gave, before any "
        "channel map: a min/max envelope of 1000 spans a channel, so peaks survive. The file "
        "is read again by the bounded parser process (the same limits as an upload)."
    ),
)
async def plot_raw_channels(
    measurement_id: int, principal: Reader, session: SessionDep, settings: SettingsDep
) -> dict[str, Any]:
    """Read the stored file in the parser child and return the thinned channels' figure."""
    measurement = _get(session, measurement_id)
    path = settings.data_dir / measurement.stored_path
    options = measurement.read_options or {}
    try:
        summary = await sandbox.get_pool().parse(
            path, measurement.format, options, parse_limits(settings), plots.PREVIEW_BUCKETS
        )
    except sandbox.ParseRefusedError as exc:
        raise _refused(exc, measurement.original_filename) from exc
    return plots.raw_channels_figure(summary["preview"], measurement.original_filename)


@router.patch(
    "/{measurement_id}",
    response_model=MeasurementOut,
    summary="Set a measurement's channel map, region, road type or notes (owner or admin).",
    description=(
        "Only the fields sent change. A `channel_map` is checked against the channels the "
        "upload's parsing found: a missing channel or one of the wrong kind (e.g. a length "
        "for the speed role) is a 422 and nothing changes; `null` removes the map (the "
        "default channel names are then used). `channel_map_from` copies the map of another "
        "recording instead, checked against this file's channels the same way."
    ),
)
def update_measurement(
    measurement_id: int, body: MeasurementPatch, principal: Writer, session: SessionDep
) -> MeasurementOut:
    """Check and apply the changes."""
    measurement = _get(session, measurement_id)
    owned_or_admin(principal, measurement.owner_id)
    changes: dict[str, Any] = {}
    sent = body.model_fields_set
    if "channel_map" in sent:
        if body.channel_map is None:
            changes["channel_map"] = None
        elif measurement.summary is None:
            raise ProblemError(
                422,
                f"measurement {measurement_id} was stored before uploads were parsed; "
                "upload it again to give it a channel map",
            )
        else:
            try:
                changes["channel_map"] = parsing.check_channel_map(
                    body.channel_map, measurement.summary
                )
            except MeasurementError as exc:
                raise ProblemError(422, str(exc), title="Invalid channel map") from exc
    if "channel_map_from" in sent and body.channel_map_from is not None:
        if "channel_map" in sent:
            raise ProblemError(
                422,
                "give either a channel map or the recording to copy it from, not both",
                title="Invalid channel map",
            )
        source = _get_source(session, body.channel_map_from)
        if source.channel_map is None:
            raise ProblemError(
                422,
                f"recording #{source.id} ({source.original_filename}) has no channel map to reuse",
                title="Invalid channel map",
            )
        if measurement.summary is None:
            raise ProblemError(
                422,
                f"recording #{measurement_id} was stored before uploads were parsed; upload it "
                "again to give it a channel map",
                title="Invalid channel map",
            )
        try:
            changes["channel_map"] = parsing.check_channel_map(
                source.channel_map, measurement.summary
            )
        except MeasurementError as exc:
            raise ProblemError(
                422,
                f"the map of recording #{source.id} does not fit this file: {exc}",
                title="Invalid channel map",
            ) from exc
    if "region" in sent:
        try:
            changes["region_id"] = service.resolve_region(session, body.region)
        except service.NotFoundError as exc:
            raise ProblemError(422, str(exc).replace("metadata.", "body.")) from exc
    if "road_type" in sent:
        changes["road_type"] = body.road_type
    if "notes" in sent:
        changes["notes"] = body.notes or ""
    if changes:
        service.update_measurement(session, measurement, changes, actor_id=principal.user.id)
    return MeasurementOut.model_validate(measurement)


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
