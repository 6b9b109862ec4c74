"""Request and response bodies of the estimation endpoints."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from roadload_service.api.text import NulFreeModel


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
    result: dict[str, Any] | None = Field(
        description="Everything `roadload.RoadEstimate.to_dict` reports (tuning, channels, ...)."
    )
    accepted: bool
    accepted_at: datetime | None
    accepted_by: int | None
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
