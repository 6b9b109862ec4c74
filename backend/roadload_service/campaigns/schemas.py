"""Request and response bodies of campaigns, drill-down, plots and comparisons.

Requests forbid unknown members, so a misspelt setting is a 422 instead of a silently ignored
default. Responses are allow-lists: a table row never reaches a client by accident.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from roadload_service.api.text import NulFreeModel

CAMPAIGN_SETTING_NAMES: tuple[str, ...] = (
    "simulations_per_situation",
    "profile_length_km",
    "virtual_customers",
    "mileage_km",
    "speed_correlation",
    "basquin_beta",
    "spatial_step_m",
    "band_per_m",
    "section_length_m",
    "theta_min",
    "speed_min_kmh",
    "usage_model",
    "usage_concentration",
    "criteria",
    "design_quantile",
    "bootstrap_replicates",
    "confidence_level",
)
"""Every `roadload.CampaignSettings` field; a test holds this list to the dataclass."""


class CampaignSettingsIn(NulFreeModel):
    """The campaign settings of METHOD.md by their canonical names; all optional.

    Types are checked here, ranges by `roadload.CampaignSettings` itself, so a bad value gets
    the library's message (the same one the CLI prints).
    """

    # strict: a JSON true is not the seed 1, nor "4" four simulations, nor 2.0 a count.
    model_config = ConfigDict(extra="forbid", strict=True)

    simulations_per_situation: int | None = Field(None, description="N, simulated customers.")
    profile_length_km: float | None = Field(None, description="L, km.")
    virtual_customers: int | None = Field(None, description="M; default: the survey size.")
    mileage_km: float | None = Field(None, description="Target life mileage, km.")
    speed_correlation: float | None = None
    basquin_beta: float | None = None
    spatial_step_m: float | None = None
    band_per_m: list[float] | None = None
    section_length_m: float | None = None
    theta_min: float | None = None
    speed_min_kmh: float | None = None
    usage_model: str | None = None
    usage_concentration: float | None = None
    criteria: list[str] | None = None
    design_quantile: float | None = None
    bootstrap_replicates: int | None = None
    confidence_level: float | None = None

    def settings_overrides(self) -> dict[str, Any]:
        """Return the settings the client gave (explicit nulls of optional settings dropped)."""
        given = self.model_dump(include=set(CAMPAIGN_SETTING_NAMES), exclude_unset=True)
        # null means "the default" for every setting; CampaignSettings would reject None for
        # most of them with a confusing type message.
        return {k: v for k, v in given.items() if v is not None}


class CampaignCreate(CampaignSettingsIn):
    """Body of ``POST /campaigns``: inputs, vehicle, seed and any setting."""

    region_id: int | None = Field(None, description="Region by id (its latest version).")
    region: str | None = Field(None, max_length=64, description="Region by name, e.g. 'A'.")
    dataset_version_id: int | None = Field(None, description="An explicit dataset version.")
    vehicle_id: int | None = Field(None, description="Default: roadload's default vehicle.")
    vehicle_overrides: dict[str, Any] | None = Field(
        None,
        description="vehicle.json values and/or tyre_stiffness_factor, e.g. {'tyre_stiffness_"
        "factor': 1.25}.",
    )
    seed: int | None = Field(None, description="Default: a random seed, recorded.")
    name: str = Field("", max_length=128)
    chunk_size: int | None = Field(
        None, ge=1, description="Simulated customers per task; the result does not depend on it."
    )


class VariantCreate(NulFreeModel):
    """Body of ``POST /campaigns/{id}/variants``: what changes; everything else is shared."""

    # strict: a JSON true is not the seed 1, nor "4" four simulations, nor 2.0 a count.
    model_config = ConfigDict(extra="forbid", strict=True)

    vehicle_overrides: dict[str, Any] | None = None
    vehicle_id: int | None = None
    name: str = Field("", max_length=128)


class CampaignOut(BaseModel):
    """A campaign, its inputs and its job's status."""

    id: int
    name: str
    owner_id: int
    status: str = Field(description="queued, running, succeeded, failed or cancelled.")
    progress: float = Field(ge=0, le=1)
    eta_s: float | None
    error: str | None
    cancel_requested: bool
    chunks_done: int
    chunks_total: int
    region: str
    region_id: int
    dataset_version_id: int
    dataset_version_number: int
    vehicle_id: int | None
    vehicle: dict[str, Any] = Field(description="The effective vehicle (overrides applied).")
    vehicle_overrides: dict[str, Any]
    settings: dict[str, Any] = Field(description="Resolved settings by canonical name.")
    seed: int
    parent_id: int | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


class CampaignList(BaseModel):
    """A page of campaigns, newest first."""

    items: list[CampaignOut]
    total: int
    limit: int
    offset: int


class SimulationOut(BaseModel):
    """One simulated profile: customer s in situation j, its draws and its damage."""

    s: int = Field(description="Simulated-customer index, 0-based.")
    situation: int = Field(description="Situation index j, 0-based, road type major.")
    road_type: str
    payload: str
    s0_m3: float
    theta: float
    speed_kmh: float
    damage: float = Field(description="Pseudo-damage of the profile (length L).")


class SimulationList(BaseModel):
    """Simulated profiles ranked by damage, most severe first."""

    criterion: str
    order: str
    total: int
    items: list[SimulationOut]


class Figure(BaseModel):
    """A Plotly figure: ``Plotly.newPlot(el, fig.data, fig.layout)``."""

    data: list[dict[str, Any]]
    layout: dict[str, Any]


class ComparisonCreate(NulFreeModel):
    """Body of ``POST /comparisons``."""

    # strict: a JSON true is not the seed 1, nor "4" four simulations, nor 2.0 a count.
    model_config = ConfigDict(extra="forbid", strict=True)

    campaign_ids: list[int] = Field(min_length=1, max_length=20)
    reference_campaign_id: int
    design_quantile: float = Field(0.99, gt=0, lt=1)
    criterion: str = Field("sprung_acceleration", max_length=64)


class ComparisonOut(BaseModel):
    """A stored comparison and its life tables (`roadload.Comparison.to_dict`)."""

    model_config = ConfigDict(from_attributes=True)

    id: int
    owner_id: int
    campaign_ids: list[int]
    reference_campaign_id: int
    design_quantile: float
    criterion: str
    created_at: datetime
    result: dict[str, Any] | None


class ComparisonList(BaseModel):
    """A page of comparisons, newest first."""

    items: list[ComparisonOut]
    total: int
    limit: int
    offset: int
