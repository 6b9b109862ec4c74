"""Measurements: the row of a completely stored upload, listing, removal with its file."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from roadload_service.audit.service import record
from roadload_service.datasets.models import Region
from roadload_service.measurements import storage
from roadload_service.measurements.metadata import MeasurementMetadata
from roadload_service.measurements.models import Measurement
from roadload_service.queries import get_or_raise, page_of, where_given

logger = logging.getLogger(__name__)


class NotFoundError(LookupError):
    """The measurement (or the region named in the metadata) does not exist."""


def resolve_region(session: Session, region: str | int | None) -> int | None:
    """Return the id of the region given by name or id; `NotFoundError` if unknown."""
    if region is None:
        return None
    if isinstance(region, int):
        found = session.get(Region, region)
    else:
        found = session.scalar(select(Region).where(Region.name == region))
    if found is None:
        raise NotFoundError(f"metadata.region: no region {region!r}")
    return found.id


def _upload_facts(upload: storage.StoredUpload) -> dict[str, Any]:
    """Return what the audit keeps of an upload: its name, its content's hash and its size."""
    return {
        "filename": upload.original_filename,
        "sha256": upload.sha256,
        "size_bytes": upload.size_bytes,
    }


def store_measurement(
    session: Session,
    upload: storage.StoredUpload,
    metadata: MeasurementMetadata,
    *,
    region_id: int | None,
    owner_id: int,
    data_dir: Path,
    summary: dict[str, Any] | None = None,
    read_options: dict[str, Any] | None = None,
    channel_map: dict[str, Any] | None = None,
) -> Measurement:
    """Move a received upload into place and commit its row.

    The file is renamed and fsynced before the row is committed, so a row always names a
    complete file; if the commit fails the file is removed again, so no orphan remains.
    ``summary``, ``read_options`` and ``channel_map`` are what parsing found and checked
    (`roadload_service.measurements.parsing`).
    """
    relative = storage.commit_file(upload, data_dir)
    measurement = Measurement(
        owner_id=owner_id,
        original_filename=upload.original_filename,
        stored_path=relative,
        sha256=upload.sha256,
        size_bytes=upload.size_bytes,
        format=metadata.format or storage.FORMATS[upload.extension],
        region_id=region_id,
        road_type=metadata.road_type,
        notes=metadata.notes,
        summary=summary,
        read_options=read_options,
        channel_map=channel_map,
    )
    try:
        session.add(measurement)
        session.flush()
        record(session, owner_id, "measurement.create", measurement.id, **_upload_facts(upload))
        session.commit()
    except BaseException:
        session.rollback()
        storage.discard(data_dir / relative)
        raise
    return measurement


def list_measurements(
    session: Session, *, owner_id: int | None, limit: int, offset: int
) -> tuple[list[Measurement], int]:
    """Return a page of measurements (all or one owner's), newest first, and their number."""
    query = where_given(select(Measurement), (Measurement.owner_id, owner_id))
    newest_first = (Measurement.created_at.desc(), Measurement.id.desc())
    return page_of(session, query, limit, offset, *newest_first)


def get_measurement(session: Session, measurement_id: int) -> Measurement:
    """Return measurement ``measurement_id``; raise `NotFoundError` if missing."""
    return get_or_raise(session, Measurement, measurement_id, NotFoundError, "measurement")


def update_measurement(
    session: Session, measurement: Measurement, changes: dict[str, Any], *, actor_id: int
) -> Measurement:
    """Apply already-checked ``changes`` (column → value) and commit, with an audit entry."""
    for column, value in changes.items():
        setattr(measurement, column, value)
    record(
        session,
        actor_id,
        "measurement.update",
        measurement.id,
        fields=sorted(changes),
    )
    session.commit()
    return measurement


def delete_measurement(
    session: Session, measurement: Measurement, *, actor_id: int, data_dir: Path
) -> None:
    """Delete the row, commit, then remove the file.

    In this order a crash in between leaves an unreferenced file (harmless, and findable by
    listing the directory), never a row whose file is gone.
    """
    path = data_dir / measurement.stored_path
    record(
        session,
        actor_id,
        "measurement.delete",
        measurement.id,
        filename=measurement.original_filename,
    )
    session.delete(measurement)
    session.commit()
    try:
        storage.discard(path)
    except OSError:
        logger.warning("measurement %s deleted but its file %s remains", measurement.id, path)
