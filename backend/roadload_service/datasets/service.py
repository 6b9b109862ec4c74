"""Creating, loading and comparing dataset versions.

A version is written from a `roadload.RegionDataset`-compatible dict (the layout and units of
reference_campaign.json) and read back as a `roadload.RegionDataset`, so a campaign can always
report, and re-run with, its own inputs.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from roadload import PAYLOADS, ROAD_TYPES, RegionDataset
from roadload_service.audit.service import record
from roadload_service.datasets.models import DatasetVersion, Region, RoadTypeStatsRow, UsageRow

SURVEY_DIR = "surveys"
"""Sub-directory of the data directory holding survey arrays, one file per distinct content."""

# Reference-document key of each statistics column, in the order of reference_campaign.json.
_STAT_COLUMNS = {
    "S0_mean": "s0_mean_m3",
    "S0_std": "s0_std_m3",
    "theta_mean": "theta_mean",
    "theta_std": "theta_std",
    "speed_mean": "speed_mean_kmh",
    "speed_std": "speed_std_kmh",
}


class NotFoundError(LookupError):
    """The region or version asked for does not exist."""


class VersionConflictError(RuntimeError):
    """Another writer created the same version number first; retry."""


class SurveyFileError(RuntimeError):
    """A version's survey file is missing or does not match its recorded hash."""


@dataclass(frozen=True)
class FieldChange:
    """One field that differs between two dataset versions.

    Attributes
    ----------
    field : str
        Dotted path in the reference_campaign.json layout, e.g. ``"road_types.city.S0_mean"``,
        ``"usage_percent.city.0%"``, ``"surveyed_customers"``, ``"survey_rows"``.
    old, new : Any
        The values in the first and the second version (for ``survey_rows``, the files'
        SHA-256 or None).
    """

    field: str
    old: Any
    new: Any


def _survey_digest(rows: npt.NDArray[np.float64]) -> str:
    # Hash shape and little-endian float64 bytes: the digest names the content, whatever the
    # machine, so identical surveys share one file and a changed file is detected on load.
    canonical = np.ascontiguousarray(rows, dtype="<f8")
    digest = hashlib.sha256(repr(canonical.shape).encode())
    digest.update(canonical.tobytes())
    return digest.hexdigest()


def _write_survey(rows: npt.NDArray[np.float64], data_dir: Path) -> tuple[str, str]:
    digest = _survey_digest(rows)
    relative = f"{SURVEY_DIR}/{digest}.npz"
    target = data_dir / relative
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        # Write then rename, so a crash never leaves a truncated file under the final name.
        fd, tmp = tempfile.mkstemp(dir=target.parent, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, survey_rows=np.ascontiguousarray(rows, dtype="<f8"))
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return relative, digest


def _read_survey(version: DatasetVersion, data_dir: Path) -> npt.NDArray[np.float64] | None:
    if version.survey_path is None:
        return None
    path = data_dir / version.survey_path
    try:
        with np.load(path) as npz:
            rows: npt.NDArray[np.float64] = np.asarray(npz["survey_rows"], dtype=np.float64)
    except (OSError, KeyError, ValueError) as exc:
        raise SurveyFileError(f"dataset version {version.id}: cannot read {path}: {exc}") from exc
    if _survey_digest(rows) != version.survey_sha256:
        raise SurveyFileError(f"dataset version {version.id}: {path} does not match its hash")
    return rows


def create_region(session: Session, name: str, description: str = "") -> Region:
    """Add a region (no versions yet) and flush it.

    Raises
    ------
    sqlalchemy.exc.IntegrityError
        If a region of that name exists (the session's transaction is left usable).
    """
    region = Region(name=name, description=description)
    with session.begin_nested():
        session.add(region)
    return region


def get_region(session: Session, name: str) -> Region:
    """Return the region called ``name``.

    Raises
    ------
    NotFoundError
        If there is none.
    """
    region = session.scalar(select(Region).where(Region.name == name))
    if region is None:
        raise NotFoundError(f"no region {name!r}")
    return region


def get_version(session: Session, region_name: str, number: int | None = None) -> DatasetVersion:
    """Return version ``number`` of a region, or its latest version when ``number`` is None.

    Raises
    ------
    NotFoundError
        If the region or the version does not exist.
    """
    region = get_region(session, region_name)
    query = select(DatasetVersion).where(DatasetVersion.region_id == region.id)
    if number is None:
        query = query.order_by(DatasetVersion.number.desc()).limit(1)
    else:
        query = query.where(DatasetVersion.number == number)
    version = session.scalar(query)
    if version is None:
        which = "any version" if number is None else f"version {number}"
        raise NotFoundError(f"region {region_name!r} has no {which}")
    return version


def create_dataset_version(
    session: Session,
    region_name: str,
    data: Mapping[str, Any],
    *,
    author_id: int | None,
    reason: str,
    data_dir: Path,
    source: str = "",
) -> DatasetVersion:
    """Validate ``data`` and store it as the region's next version.

    Parameters
    ----------
    session : sqlalchemy.orm.Session
        The caller commits (or rolls back); the version is flushed inside a savepoint.
    region_name : str
        An existing region.
    data : Mapping[str, Any]
        One region of reference_campaign.json: ``road_types`` (S0 in m³, θ, speed km/h),
        ``usage_percent`` (percent by road type and payload, summing to 100 ± 0.1),
        ``surveyed_customers``, optionally ``survey_rows`` (respondents × 15, percent).
    author_id : int or None
        The user making the change; None for the system (seed).
    reason : str
        Why the version exists (shown in its history); must not be blank.
    data_dir : pathlib.Path
        Where the survey array file is written.
    source : str, optional
        Provenance of the numbers, e.g. the paper or the survey's name.

    Returns
    -------
    DatasetVersion
        Numbered one more than the region's latest, its parent being that latest version.

    Raises
    ------
    roadload.DatasetError
        If ``data`` is not a valid dataset (nothing is stored).
    ValueError
        If ``reason`` is blank.
    NotFoundError
        If the region does not exist.
    VersionConflictError
        If a concurrent writer took the same number; retry in a new transaction.
    """
    if not reason.strip():
        raise ValueError("a dataset version needs a reason")
    # Validation first: nothing touches the database or the disk for an invalid dataset.
    dataset = RegionDataset.from_dict(region_name, data, source=source)
    region = get_region(session, region_name)
    latest = session.scalar(
        select(DatasetVersion)
        .where(DatasetVersion.region_id == region.id)
        .order_by(DatasetVersion.number.desc())
        .limit(1)
    )
    survey_path = survey_sha = None
    respondents = None
    if dataset.survey_rows is not None:
        # Written before the row: if the transaction then fails, an unreferenced file remains,
        # which is harmless (files are named by content and never overwritten).
        survey_path, survey_sha = _write_survey(dataset.survey_rows, data_dir)
        respondents = int(dataset.survey_rows.shape[0])
    version = DatasetVersion(
        region=region,
        number=1 if latest is None else latest.number + 1,
        parent_id=None if latest is None else latest.id,
        author_id=author_id,
        reason=reason,
        source=source,
        surveyed_customers=dataset.surveyed_customers,
        survey_path=survey_path,
        survey_sha256=survey_sha,
        survey_respondents=respondents,
    )
    version.road_stats = [
        RoadTypeStatsRow(
            road_type=road,
            **{col: stats[key] for key, col in _STAT_COLUMNS.items()},
        )
        for road in ROAD_TYPES
        for stats in [dataset.road_types[road].to_dict()]
    ]
    version.usage = [
        UsageRow(road_type=road, payload=payload, percent=dataset.usage_percent[road][payload])
        for road in ROAD_TYPES
        for payload in PAYLOADS
    ]
    try:
        with session.begin_nested():
            session.add(version)
            session.flush()
            record(
                session,
                author_id,
                "dataset_version.create",
                version.id,
                region=region_name,
                number=version.number,
                reason=reason,
            )
    except IntegrityError as exc:
        raise VersionConflictError(
            f"region {region_name!r}: version {version.number} was created concurrently"
        ) from exc
    return version


def version_document(version: DatasetVersion) -> dict[str, Any]:
    """Return a version's tables in the reference_campaign.json layout (without survey rows)."""
    return {
        "surveyed_customers": version.surveyed_customers,
        "road_types": {
            row.road_type: {key: getattr(row, col) for key, col in _STAT_COLUMNS.items()}
            for row in version.road_stats
        },
        "usage_percent": {
            road: {row.payload: row.percent for row in version.usage if row.road_type == road}
            for road in ROAD_TYPES
        },
    }


def load_version(version: DatasetVersion, data_dir: Path) -> RegionDataset:
    """Return a stored version as the `roadload.RegionDataset` a campaign runs with.

    Raises
    ------
    SurveyFileError
        If the version has survey rows whose file is missing or altered.
    """
    doc = version_document(version)
    rows = _read_survey(version, data_dir)
    if rows is not None:
        doc["survey_rows"] = rows
    name = version.region.name
    source = version.source or f"roadload dataset {name} version {version.number}"
    # Stored: accepted when it was created, so a bound added since does not lock it out.
    return RegionDataset.from_dict(name, doc, source=source, stored=True)


def diff_versions(old: DatasetVersion, new: DatasetVersion) -> list[FieldChange]:
    """List the fields that differ between two versions (of the same region or not).

    Returns
    -------
    list of FieldChange
        In a stable order: surveyed customers, road statistics (road type major, then the
        reference keys), usage (road type major, payload minor), survey rows. Empty when equal.
    """
    changes: list[FieldChange] = []
    a, b = version_document(old), version_document(new)
    if a["surveyed_customers"] != b["surveyed_customers"]:
        changes.append(
            FieldChange("surveyed_customers", a["surveyed_customers"], b["surveyed_customers"])
        )
    for road in ROAD_TYPES:
        for key in _STAT_COLUMNS:
            x, y = a["road_types"][road][key], b["road_types"][road][key]
            if x != y:
                changes.append(FieldChange(f"road_types.{road}.{key}", x, y))
    for road in ROAD_TYPES:
        for payload in PAYLOADS:
            x, y = a["usage_percent"][road][payload], b["usage_percent"][road][payload]
            if x != y:
                changes.append(FieldChange(f"usage_percent.{road}.{payload}", x, y))
    if old.survey_sha256 != new.survey_sha256:
        changes.append(FieldChange("survey_rows", old.survey_sha256, new.survey_sha256))
    return changes
