"""Request and response bodies of the estimation endpoints."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from roadload_service.api.text import NulFreeModel
from roadload_service.datasets.schemas import VersionDetail


class EstimationCreate(NulFreeModel):
    """Body of ``POST /estimations``."""

    model_config = ConfigDict(extra="forbid")

    measurement_id: int = Field(description="A parsed measurement (its channel map is used).")
    vehicle_id: int | None = Field(
        default=None, description="Nominal vehicle of the filter; default: roadload's default."
    )
    payload: Literal["0%", "50%", "100%"] = Field(
        default="0%", description="Payload during the recording (selects the sprung mass)."
    )
    smoother: bool = Field(default=False, description="Run the RTS smoother after the filter.")
    time_varying: bool = Field(
        default=False, description="Propagate the covariance step by step (slower)."
    )
    calibrate: bool = Field(
        default=False,
        description=(
            "Calibrate ks/ms and cs/ms from the recording's travel and body acceleration and "
            "filter with the calibrated car; a recording that cannot support it fails the "
            "estimation with the reason."
        ),
    )


class SectionOut(BaseModel):
    """Statistics of one complete 200 m section of the estimated profile."""

    index: int
    start_m: float
    end_m: float
    variance_m2: float
    iri_m_per_km: float


class EstimationOut(BaseModel):
    """An estimation: inputs, its job's status and, once succeeded, the road statistics."""

    id: int
    owner_id: int
    measurement_id: int | None
    vehicle_id: int | None
    vehicle: dict[str, Any] = Field(description="The vehicle.json the filter ran with.")
    payload: str
    smoother: bool
    time_varying: bool
    calibrate: bool = Field(description="Whether the vehicle is calibrated from the recording.")
    job_id: int | None
    status: str = Field(description="queued, running, succeeded, failed or cancelled.")
    progress: float
    attempts: int
    error: str | None
    cancel_requested: bool
    created_at: datetime
    started_at: datetime | None
    heartbeat_at: datetime | None
    finished_at: datetime | None
    s0_m3: float | None = Field(description="S0 over 0.05–1 m⁻¹ (w = 2), m³.")
    theta: float | None = Field(description="Gamma shape θ (null: no modulation found).")
    mean_speed_kmh: float | None
    iri_m_per_km: float | None
    iso_class: str | None
    length_m: float | None
    sections: list[SectionOut] | None
    calibration: dict[str, Any] | None = Field(
        description=(
            "With calibrate, once succeeded: vehicle_nominal, vehicle_calibrated, parameters "
            "(nominal, value, standard_error, identified, source), body_nominal, "
            "body_calibrated, fit and mass (`roadload.VehicleCalibration.to_dict`)."
        )
    )
    innovation_whiteness: dict[str, Any] | None = Field(
        description="Whiteness of the filter's innovations: nominal (and calibrated) run."
    )
    theta_uncorrected: float | None = Field(
        description="Plain gamma-MLE θ, without the section-grid bias correction of theta."
    )
    result: dict[str, Any] | None = Field(
        description="Everything `roadload.RoadEstimate.to_dict` reports (tuning, channels, ...)."
    )
    accepted: bool
    accepted_at: datetime | None
    accepted_by: int | None
    accepted_by_name: str | None = Field(description="Who accepted it, by user name.")
    region_id: int | None = Field(description="Region it is evidence for, once accepted.")
    road_type: str | None = Field(description="Road type it is evidence for, once accepted.")


class EstimationList(BaseModel):
    """A page of estimations, newest first."""

    items: list[EstimationOut]
    total: int
    limit: int
    offset: int


class FromEstimations(NulFreeModel):
    """Body of ``POST /regions/{id}/versions/from-estimations``."""

    model_config = ConfigDict(extra="forbid")

    reason: str = Field(min_length=1, max_length=10_000, description="Why the data changed.")
    confirm: bool = Field(
        default=False,
        description="Build even when values would be kept from the latest version (a road type "
        "below the drives-per-road-type minimum); without it such a build is a 409 saying what "
        "would be stored.",
    )


class AcceptEstimation(NulFreeModel):
    """Optional body of ``POST /estimations/{id}/accept``."""

    model_config = ConfigDict(extra="forbid")

    confirm: bool = Field(
        default=False,
        description="Accept an estimation that found no θ modulation anyway; without it such "
        "an accept is a 409 saying what would be stored.",
    )


class KeptStatisticsOut(BaseModel):
    """Statistics of one road type that kept the previous version's values, and why."""

    road_type: str
    statistics: list[str] = Field(description="E.g. S0_std, theta_std, speed_std.")
    reason: str = Field(description="E.g. '2 drives; at least 5 are needed for a std'.")
    from_version: int = Field(description="The version the values were kept from.")


class RoadTypeEvidenceOut(BaseModel):
    """What the drives of one road type gave the new version."""

    estimation_ids: list[int] = Field(description="The accepted estimations used, one a drive.")
    drives: int
    theta_drives: int = Field(description="Drives with a finite θ (θ's mean and std use them).")
    from_drives: list[str] = Field(description="Statistics computed from the drives.")
    kept_previous: list[str] = Field(description="Statistics kept from the previous version.")


class EvidenceOut(BaseModel):
    """How a version built from estimations used its evidence."""

    min_drives_for_std: int = Field(
        description="Drives needed for a standard deviation (ROADLOAD_EVIDENCE_MIN_DRIVES_FOR_STD)."
    )
    previous_version: int = Field(description="The version the rest was carried over from.")
    road_types: dict[str, RoadTypeEvidenceOut]
    kept: list[KeptStatisticsOut] = Field(
        description="Road types and statistics that kept their previous values, and why."
    )
    ignored_estimation_ids: list[int] = Field(
        description="Accepted estimations not used: a newer one of the same recording was."
    )
    message: str = Field(description="The same in one sentence, as the version's source ends.")


class VersionFromEstimationsOut(VersionDetail):
    """Answer of ``POST /regions/{id}/versions/from-estimations``: version and evidence."""

    evidence: EvidenceOut
