"""Regions and versions addressed by id, as the API does: listing, creation with audit.

Builds on `roadload_service.datasets.service` (validation, numbering, survey files); every
function that writes commits its unit of work, audit entries included, or nothing.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from roadload_service.audit.service import record
from roadload_service.datasets.models import DatasetVersion, Region
from roadload_service.datasets.service import (
    NotFoundError,
    create_dataset_version,
    create_region,
    load_version,
    version_document,
)


class RegionExistsError(RuntimeError):
    """A region of that name exists already."""


def list_regions(session: Session, *, limit: int, offset: int) -> tuple[list[Region], int]:
    """Return a page of regions ordered by name, and their number."""
    total = session.scalar(select(func.count()).select_from(Region)) or 0
    rows = session.scalars(select(Region).order_by(Region.name).limit(limit).offset(offset))
    return list(rows), total


def latest_numbers(session: Session, region_ids: list[int]) -> dict[int, int]:
    """Return the latest version number of each region that has one."""
    if not region_ids:
        return {}
    rows = session.execute(
        select(DatasetVersion.region_id, func.max(DatasetVersion.number))
        .where(DatasetVersion.region_id.in_(region_ids))
        .group_by(DatasetVersion.region_id)
    )
    return {region_id: number for region_id, number in rows}


def region_by_id(session: Session, region_id: int) -> Region:
    """Return region ``region_id``; raise `NotFoundError` if missing."""
    region = session.get(Region, region_id)
    if region is None:
        raise NotFoundError(f"no region {region_id}")
    return region


def version_by_number(session: Session, region_id: int, number: int) -> DatasetVersion:
    """Return version ``number`` of region ``region_id``; raise `NotFoundError` if missing."""
    region = region_by_id(session, region_id)
    version = session.scalar(
        select(DatasetVersion).where(
            DatasetVersion.region_id == region.id, DatasetVersion.number == number
        )
    )
    if version is None:
        raise NotFoundError(f"region {region.name!r} has no version {number}")
    return version


def latest_version(session: Session, region_id: int) -> DatasetVersion:
    """Return the newest version of region ``region_id``; raise `NotFoundError` if none."""
    region = region_by_id(session, region_id)
    version = session.scalar(
        select(DatasetVersion)
        .where(DatasetVersion.region_id == region.id)
        .order_by(DatasetVersion.number.desc())
        .limit(1)
    )
    if version is None:
        raise NotFoundError(f"region {region.name!r} has no version")
    return version


def list_versions(
    session: Session, region_id: int, *, limit: int, offset: int
) -> tuple[list[DatasetVersion], int]:
    """Return a page of a region's versions, newest first, and their number."""
    region = region_by_id(session, region_id)
    query = select(DatasetVersion).where(DatasetVersion.region_id == region.id)
    total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
    rows = session.scalars(query.order_by(DatasetVersion.number.desc()).limit(limit).offset(offset))
    return list(rows), total


def create_region_with_version(
    session: Session,
    *,
    name: str,
    description: str,
    data: Mapping[str, Any],
    reason: str,
    source: str,
    actor_id: int,
    data_dir: Path,
) -> tuple[Region, DatasetVersion]:
    """Create a region and its version 1 together, and commit; on any error store nothing.

    Raises
    ------
    RegionExistsError
        If the name is taken.
    roadload.DatasetError
        If ``data`` is not a valid dataset.
    """
    try:
        region = create_region(session, name, description)
    except IntegrityError as exc:
        session.rollback()
        raise RegionExistsError(f"a region named {name!r} exists") from exc
    try:
        record(session, actor_id, "region.create", region.id, name=name)
        version = create_dataset_version(
            session, name, data, author_id=actor_id, reason=reason, data_dir=data_dir, source=source
        )
        session.commit()
    except BaseException:
        session.rollback()
        raise
    return region, version


def add_version(
    session: Session,
    region: Region,
    data: Mapping[str, Any],
    *,
    reason: str,
    source: str,
    actor_id: int,
    data_dir: Path,
    via: str = "api",
) -> DatasetVersion:
    """Store ``data`` as the region's next version and commit (nothing on error).

    Parameters
    ----------
    via : str
        How the data arrived (``"api"``, ``"import-json"``, ``"import-csv"``,
        ``"survey-csv"``), kept in the audit log.

    Raises
    ------
    roadload.DatasetError
        If ``data`` is not a valid dataset.
    roadload_service.datasets.service.VersionConflictError
        If a concurrent writer took the number.
    """
    try:
        version = create_dataset_version(
            session,
            region.name,
            data,
            author_id=actor_id,
            reason=reason,
            data_dir=data_dir,
            source=source,
        )
        if via != "api":
            record(
                session,
                actor_id,
                "dataset_version.import",
                version.id,
                region=region.name,
                number=version.number,
                via=via,
            )
        session.commit()
    except BaseException:
        session.rollback()
        raise
    return version


def full_document(version: DatasetVersion, data_dir: Path) -> dict[str, Any]:
    """Return a version in the reference_campaign layout, survey rows included when present.

    Raises
    ------
    roadload_service.datasets.service.SurveyFileError
        If the survey file is missing or altered.
    """
    doc = version_document(version)
    if version.survey_path is not None:
        rows = load_version(version, data_dir).survey_rows
        if rows is not None:
            doc["survey_rows"] = np.asarray(rows).tolist()
    return doc
