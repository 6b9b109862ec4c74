"""Accepted estimations as evidence, and the dataset versions built from them: one rule each.

*One upload, one drive.* A measurement (an upload) contributes at most one accepted estimation.
Accepting another estimation of the same measurement replaces the earlier acceptance: the
earlier one is marked not accepted, in the same transaction, and both changes are audited. A
partial unique index on ``estimations(measurement_id) WHERE accepted_at IS NOT NULL``
(migration 0009) makes the database refuse a second one whatever the client, so two concurrent
accepts of different estimations of one upload end with one accepted and a 409 for the other.

*A standard deviation needs drives.* A new dataset version built from the accepted evidence of a
region takes, per road type, the means of S0, θ and speed from its drives, but a standard
deviation only from at least ``Settings.evidence_min_drives_for_std`` drives (default 5):
three estimations of one 1 km upload once gave S0 std 1.7·10⁻²⁰ and θ std 0, which a campaign
would read as "every road of this type is exactly alike". With fewer drives the road type keeps
the previous version's std, and the response, the version's ``source`` and the audit entry say
which road types and statistics kept their previous values, and why. θ counts only the drives
whose θ is finite. Uploads of the same bytes (same SHA-256) are one recording, so one drive:
the newest accepted estimation of such a recording is used and the others are listed as
ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sqlalchemy import select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from roadload import ROAD_TYPES
from roadload_service.audit.service import record
from roadload_service.datasets import catalog
from roadload_service.datasets.models import DatasetVersion, Region
from roadload_service.datasets.service import create_dataset_version
from roadload_service.db import utcnow
from roadload_service.estimations.models import Estimation
from roadload_service.estimations.service import EstimationInputError, EstimationStateError
from roadload_service.jobs.models import Job, JobStatus
from roadload_service.measurements.models import Measurement
from roadload_service.settings import Settings

MEANS = ("S0_mean", "theta_mean", "speed_mean")
"""Statistics taken from the drives whenever a road type has one."""

STDS = ("S0_std", "theta_std", "speed_std")
"""Statistics taken from the drives only when there are enough of them."""


# -- acceptance ---------------------------------------------------------------------------------
class ConfirmationRequiredError(Exception):
    """A request that would store weak evidence, sent without ``confirm``.

    The message says exactly what would be stored (shown to the user, who may then confirm).
    """


def _accepted_others(session: Session, row: Estimation) -> list[Estimation]:
    if row.measurement_id is None:
        return []
    return list(
        session.scalars(
            select(Estimation)
            .where(
                Estimation.measurement_id == row.measurement_id,
                Estimation.accepted_at.is_not(None),
                Estimation.id != row.id,
            )
            .order_by(Estimation.id)
        )
    )


def _evidence_of(source: Measurement | Estimation) -> dict[str, Any]:
    """Return what an accepted estimation is evidence of: its measurement's region and road type.

    ``source`` is the measurement (when accepting) or an accepted estimation, which keeps them.
    """
    return {"region_id": source.region_id, "road_type": source.road_type}


def accept_estimation(
    session: Session, row: Estimation, *, actor_id: int, confirm: bool = False
) -> Estimation:
    """Make a succeeded estimation the evidence of its measurement, replacing an earlier one.

    The estimation becomes evidence for its measurement's region and road type. An estimation
    of the same measurement accepted earlier is marked not accepted (audited as
    ``estimation.unaccept`` with ``replaced_by``), in the same transaction, so the measurement
    counts as one drive.

    Parameters
    ----------
    session : sqlalchemy.orm.Session
        Committed by this call (rolled back on an error).
    row : Estimation
        The estimation to accept.
    actor_id : int
        Who accepts (owner or admin; the view checks).
    confirm : bool, optional
        Accept an estimation that found no θ modulation (θ infinite or missing) anyway.

    Returns
    -------
    Estimation
        ``row``, refreshed.

    Raises
    ------
    EstimationStateError
        Not succeeded, already accepted, or another estimation of the same measurement was
        accepted concurrently (retry: the retry replaces that one).
    EstimationInputError
        Its measurement is gone or has no region or road type.
    ConfirmationRequiredError
        θ is infinite or missing and ``confirm`` is false; nothing changed.
    """
    job = session.get(Job, row.job_id) if row.job_id is not None else None
    if job is None or job.status != JobStatus.SUCCEEDED.value:
        status = job.status if job is not None else "no job"
        raise EstimationStateError(
            f"estimation {row.id} has not succeeded ({status}); only a succeeded one is accepted"
        )
    if row.accepted_at is not None:
        raise EstimationStateError(f"estimation {row.id} is already accepted")
    measurement = (
        session.get(Measurement, row.measurement_id) if row.measurement_id is not None else None
    )
    if measurement is None:
        raise EstimationInputError(f"estimation {row.id}: its measurement was deleted")
    if measurement.region_id is None or measurement.road_type is None:
        raise EstimationInputError(
            f"measurement {measurement.id} has no region or road type; set them on the "
            "recording's page first",
            field="region_id" if measurement.region_id is None else "road_type",
        )
    if not confirm and (row.theta is None or not math.isfinite(row.theta)):
        region = session.get(Region, measurement.region_id)
        where = f"region {region.name!r}" if region is not None else "its region"
        raise ConfirmationRequiredError(
            f"estimation {row.id} found no θ modulation ({_shown(row.theta)}): accepted, it "
            f"is a {measurement.road_type} drive of {where} whose S0 and speed count towards "
            f"the next version and whose θ does not (θ's mean and std for "
            f"{measurement.road_type} come from the other drives, or stay as they are)"
        )
    replaced = _accepted_others(session, row)
    for earlier in replaced:
        # Conditional, like the accept below: a concurrent replacement of the same one wins
        # once, and the unique index settles the rest.
        session.execute(
            update(Estimation)
            .where(Estimation.id == earlier.id, Estimation.accepted_at.is_not(None))
            .values(accepted_at=None, accepted_by=None, region_id=None, road_type=None)
            .execution_options(synchronize_session=False)
        )
        record(
            session,
            actor_id,
            "estimation.unaccept",
            earlier.id,
            measurement_id=measurement.id,
            replaced_by=row.id,
            **_evidence_of(earlier),
            reason="another estimation of the same measurement was accepted: one upload is "
            "one drive",
        )
    try:
        # Conditional: of two concurrent accepts of this row, one changes it and the other
        # gets a 409; the partial unique index refuses a second accepted row of the upload.
        result = session.execute(
            update(Estimation)
            .where(Estimation.id == row.id, Estimation.accepted_at.is_(None))
            .values(accepted_at=utcnow(), accepted_by=actor_id, **_evidence_of(measurement))
            .execution_options(synchronize_session=False)
        )
    except IntegrityError:
        session.rollback()
        raise EstimationStateError(
            f"another estimation of measurement {measurement.id} was accepted at the same "
            f"time; retry to make estimation {row.id} its evidence instead"
        ) from None
    if not getattr(result, "rowcount", 0):
        session.rollback()
        raise EstimationStateError(f"estimation {row.id} is already accepted")
    record(
        session,
        actor_id,
        "estimation.accept",
        row.id,
        measurement_id=measurement.id,
        **_evidence_of(measurement),
        s0_m3=row.s0_m3,
        # JSON has no ∞ (PostgreSQL refuses it): a θ without modulation is recorded as null
        theta=row.theta if row.theta is not None and math.isfinite(row.theta) else None,
        mean_speed_kmh=row.mean_speed_kmh,
        replaces=[e.id for e in replaced],
    )
    session.commit()
    for earlier in replaced:
        session.refresh(earlier)
    session.refresh(row)
    return row


# -- statistics ---------------------------------------------------------------------------------
@dataclass
class RoadTypeEvidence:
    """What the drives of one road type give a new version.

    Attributes
    ----------
    road_type : str
    estimation_ids : list of int
        The accepted estimations used, one per drive.
    drives : int
        How many drives (S0 and speed use all of them).
    theta_drives : int
        How many of them have a finite θ (θ's mean and std use only these).
    values : dict
        The statistics taken from the drives (reference_campaign.json keys and units).
    kept : dict
        Statistic → why it keeps the previous version's value.
    """

    road_type: str
    estimation_ids: list[int]
    drives: int
    theta_drives: int
    values: dict[str, float] = field(default_factory=dict)
    kept: dict[str, str] = field(default_factory=dict)


def _shown(theta: float | None) -> str:
    return "no θ" if theta is None else f"θ = {theta:g}".replace("inf", "∞")


def _mean(values: list[float]) -> float:
    return float(np.mean(np.asarray(values, dtype=np.float64)))


def _std(values: list[float]) -> float:
    # The sample standard deviation (n − 1), as the paper's tables give.
    return float(np.std(np.asarray(values, dtype=np.float64), ddof=1))


def _too_few(n: int, min_drives: int, with_theta: bool = False) -> str:
    what = ("drive" if n == 1 else "drives") + (" with a finite θ" if with_theta else "")
    return (
        f"{n} {what}; at least {min_drives} are needed for a standard deviation "
        "(ROADLOAD_EVIDENCE_MIN_DRIVES_FOR_STD)"
    )


def road_type_evidence(rows: list[Estimation], min_drives: int) -> dict[str, RoadTypeEvidence]:
    """Return, per road type, the statistics its drives give and those they cannot.

    Parameters
    ----------
    rows : list of Estimation
        Accepted estimations, one per drive (with ``road_type``, ``s0_m3``, ``theta``,
        ``mean_speed_kmh``).
    min_drives : int
        Drives needed for a standard deviation (at least 2).

    Returns
    -------
    dict
        Road type → `RoadTypeEvidence`. A road type none of whose drives has a finite θ is
        left out (no θ mean can be formed; it keeps all its previous values).
    """
    by_type: dict[str, list[Estimation]] = {}
    for row in rows:
        if row.road_type is not None and row.s0_m3 is not None:
            by_type.setdefault(row.road_type, []).append(row)
    out: dict[str, RoadTypeEvidence] = {}
    for road, group in by_type.items():
        thetas = [float(r.theta) for r in group if r.theta is not None and math.isfinite(r.theta)]
        if not thetas:
            continue
        s0 = [float(r.s0_m3 or 0.0) for r in group]
        speed = [float(r.mean_speed_kmh or 0.0) for r in group]
        ev = RoadTypeEvidence(
            road_type=road,
            estimation_ids=sorted(r.id for r in group),
            drives=len(group),
            theta_drives=len(thetas),
        )
        ev.values.update(S0_mean=_mean(s0), theta_mean=_mean(thetas), speed_mean=_mean(speed))
        if len(group) >= min_drives:
            ev.values.update(S0_std=_std(s0), speed_std=_std(speed))
        else:
            ev.kept["S0_std"] = ev.kept["speed_std"] = _too_few(len(group), min_drives)
        if len(thetas) >= min_drives:
            ev.values["theta_std"] = _std(thetas)
        else:
            ev.kept["theta_std"] = _too_few(len(thetas), min_drives, with_theta=True)
        out[road] = ev
    return out


def _one_per_recording(
    session: Session, rows: list[Estimation]
) -> tuple[list[Estimation], list[int]]:
    """Keep the newest accepted estimation of each recording; return (kept, ignored ids).

    A recording is a measurement's bytes (its SHA-256): the same file uploaded twice is one
    drive. An estimation whose measurement was deleted is a recording of its own.
    """
    ids = [r.measurement_id for r in rows if r.measurement_id is not None]
    digests: dict[int, str] = {}
    if ids:
        query = select(Measurement.id, Measurement.sha256).where(Measurement.id.in_(ids))
        digests = {mid: digest for mid, digest in session.execute(query)}
    newest: dict[str, Estimation] = {}
    for row in rows:
        digest = digests.get(row.measurement_id) if row.measurement_id is not None else None
        key = f"sha256:{digest}" if digest is not None else f"estimation:{row.id}"
        best = newest.get(key)
        if best is None or (row.accepted_at, row.id) > (best.accepted_at, best.id):
            newest[key] = row
    kept = sorted(newest.values(), key=lambda r: r.id)
    chosen = {r.id for r in kept}
    return kept, sorted(r.id for r in rows if r.id not in chosen)


# -- the version --------------------------------------------------------------------------------
class InvalidDatasetError(EstimationInputError):
    """The version the evidence would make is refused by the dataset checks."""


def _kept_sentence(entry: dict[str, Any], report: EvidenceReport) -> str:
    """Say what a road type would store: which statistics come from which version, and why."""
    road = entry["road_type"]
    ev = report.road_types.get(road)
    stats = ", ".join(_STAT_WORDS[s] for s in entry["statistics"])
    drives = ""
    if ev is not None:
        theta_only = entry["statistics"] == ["theta_std"]
        n = ev.theta_drives if theta_only else ev.drives
        what = ("drive" if n == 1 else "drives") + (" with a finite θ" if theta_only else "")
        drives = f": {n} {what}, fewer than {report.min_drives_for_std}"
        return f"{stats} kept from version {entry['from_version']} for {road}{drives}"
    return f"{stats} kept from version {entry['from_version']} for {road} ({entry['reason']})"


_STAT_WORDS = {
    "S0_mean": "S0 mean",
    "theta_mean": "θ mean",
    "speed_mean": "speed mean",
    "S0_std": "S0 std",
    "theta_std": "θ std",
    "speed_std": "speed std",
}


@dataclass
class EvidenceReport:
    """What a version built from estimations took from them and what it kept, and why.

    Attributes
    ----------
    min_drives_for_std : int
        The rule in force.
    previous_number : int
        The version the rest was carried over from.
    road_types : dict
        Road type → `RoadTypeEvidence`, for the road types updated from drives.
    ignored_estimation_ids : list of int
        Accepted estimations not used: a newer one of the same recording was.
    without_theta : list of str
        Road types with accepted drives, none with a finite θ: all values kept.
    """

    min_drives_for_std: int
    previous_number: int
    road_types: dict[str, RoadTypeEvidence]
    ignored_estimation_ids: list[int]
    without_theta: list[str]

    def kept(self) -> list[dict[str, Any]]:
        """Return one entry per road type whose statistics kept their previous values."""
        out: list[dict[str, Any]] = []
        for road in ROAD_TYPES:
            ev = self.road_types.get(road)
            if ev is not None and ev.kept:
                if "S0_std" in ev.kept and ev.theta_drives < ev.drives:
                    # Both counts matter: "3 drives (2 with a finite θ); at least 5 ...".
                    reason = ev.kept["S0_std"].replace(
                        "drives;", f"drives ({ev.theta_drives} with a finite θ);", 1
                    )
                else:
                    reason = ev.kept.get("S0_std", ev.kept.get("theta_std", ""))
                out.append(
                    {
                        "road_type": road,
                        "statistics": [s for s in STDS if s in ev.kept],
                        "reason": reason,
                        "from_version": self.previous_number,
                    }
                )
            elif road in self.without_theta:
                out.append(
                    {
                        "road_type": road,
                        "statistics": [*MEANS, *STDS],
                        "reason": "no accepted drive has a finite θ (no section variance "
                        "modulation was found)",
                        "from_version": self.previous_number,
                    }
                )
        return out

    def message(self) -> str:
        """Return the sentence shown with the version: which values were kept, and why."""
        parts = []
        for entry in self.kept():
            parts.append(
                f"{entry['road_type']}: {', '.join(entry['statistics'])} kept from version "
                f"{entry['from_version']} ({entry['reason']})"
            )
        if self.ignored_estimation_ids:
            parts.append(
                "estimations "
                + ", ".join(str(i) for i in self.ignored_estimation_ids)
                + " not used: a newer estimation of the same recording was"
            )
        if not parts:
            return (
                "every updated road type has at least "
                f"{self.min_drives_for_std} drives: means and stds come from them"
            )
        return "; ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """Return the report as the API and the audit log show it."""
        return {
            "min_drives_for_std": self.min_drives_for_std,
            "previous_version": self.previous_number,
            "road_types": {
                road: {
                    "estimation_ids": ev.estimation_ids,
                    "drives": ev.drives,
                    "theta_drives": ev.theta_drives,
                    "from_drives": [s for s in (*MEANS, *STDS) if s in ev.values],
                    "kept_previous": [s for s in STDS if s in ev.kept],
                }
                for road, ev in sorted(self.road_types.items())
            },
            "kept": self.kept(),
            "ignored_estimation_ids": self.ignored_estimation_ids,
            "message": self.message(),
        }


def version_from_estimations(
    session: Session,
    settings: Settings,
    region: Region,
    *,
    actor_id: int,
    reason: str,
    confirm: bool = False,
) -> tuple[DatasetVersion, EvidenceReport]:
    """Build the region's next dataset version from its accepted estimations, and commit.

    Per road type with drives, the means come from them, and each standard deviation too when
    there are at least ``settings.evidence_min_drives_for_std`` drives (for θ: drives with a
    finite θ); otherwise that std is the latest version's. The other road types, the usage
    table, the surveyed customers and the survey rows are carried over from the latest
    version. The version's ``source`` names the estimations used and what was kept and why;
    the audit entry holds the full report.

    A version that would keep any previous value (a road type below the drives-per-road-type
    minimum, or without a finite θ) is built only with ``confirm``: without it
    `ConfirmationRequiredError` says what would be stored, and nothing is.

    Returns
    -------
    DatasetVersion, EvidenceReport
        The new version, and what it took from the drives and what it kept.

    Raises
    ------
    EstimationInputError
        Nothing accepted for the region (or nothing with a finite θ), no version to carry the
        rest over from, or a resulting dataset the core refuses.
    InvalidDatasetError
        The resulting dataset is refused by the dataset checks (the core's `DatasetError`).
    ConfirmationRequiredError
        Values would be kept from the latest version and ``confirm`` is false.
    roadload_service.datasets.service.VersionConflictError
        A concurrent writer took the version number; retry.
    """
    accepted = list(
        session.scalars(
            select(Estimation)
            .where(Estimation.region_id == region.id, Estimation.accepted_at.is_not(None))
            .order_by(Estimation.id)
        )
    )
    if not accepted:
        raise EstimationInputError(f"region {region.name!r} has no accepted estimation")
    rows, ignored = _one_per_recording(session, accepted)
    min_drives = settings.evidence_min_drives_for_std
    evidence = road_type_evidence(rows, min_drives)
    if not evidence:
        raise EstimationInputError(
            f"region {region.name!r}: no accepted estimation has a finite θ (no section "
            "variance modulation was found), so no road type can be updated"
        )
    try:
        latest = catalog.latest_version(session, region.id)
    except LookupError as exc:
        raise EstimationInputError(str(exc)) from None
    document = catalog.full_document(latest, settings.data_dir)
    for road, ev in evidence.items():
        previous = document["road_types"].get(road)
        if previous is None and ev.kept:
            raise EstimationInputError(
                f"region {region.name!r}: version {latest.number} has no {road} values to keep "
                f"while {road} has too few drives for a standard deviation ({ev.drives})"
            )
        document["road_types"][road] = {**(previous or {}), **ev.values}
    report = EvidenceReport(
        min_drives_for_std=min_drives,
        previous_number=latest.number,
        road_types=evidence,
        ignored_estimation_ids=ignored,
        without_theta=sorted(
            {r.road_type for r in rows if r.road_type is not None} - set(evidence)
        ),
    )
    if not confirm and report.kept():
        raise ConfirmationRequiredError(
            f"region {region.name!r}: the new version would store "
            + "; ".join(_kept_sentence(entry, report) for entry in report.kept())
        )
    per_type = "; ".join(
        f"{road}: {', '.join(str(i) for i in evidence[road].estimation_ids)}"
        for road in ROAD_TYPES
        if road in evidence
    )
    source = (
        f"roadload road estimation: accepted estimations {per_type}; other road types, usage "
        f"and survey carried over from version {latest.number}. {report.message()}"
    )
    try:
        version = create_dataset_version(
            session,
            region.name,
            document,
            author_id=actor_id,
            reason=reason,
            data_dir=settings.data_dir,
            source=source,
        )
    except ValueError as exc:  # roadload.DatasetError included
        session.rollback()
        text = str(exc)
        # The dataset checks name the region themselves; say it once.
        raise InvalidDatasetError(
            text if region.name in text else f"region {region.name!r}: {text}"
        ) from None
    record(
        session,
        actor_id,
        "dataset_version.from_estimations",
        version.id,
        region=region.name,
        number=version.number,
        parent_number=latest.number,
        estimation_ids=sorted(i for ev in evidence.values() for i in ev.estimation_ids),
        road_types=sorted(evidence),
        reason=reason,
        evidence=report.to_dict(),
    )
    session.commit()
    return version, report
