"""Request and response bodies of sensitivity studies.

A study's request is a campaign's (`roadload_service.campaigns.schemas.CampaignCreate`: the
inputs, the vehicle, the seed and every METHOD.md setting of the baseline) plus its factors
and an optional reference campaign. Requests forbid unknown members; responses are
allow-lists.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from roadload_service.api.text import NulFreeModel
from roadload_service.campaigns.schemas import CampaignCreate

MAX_LEVELS = 40
"""Most levels of one factor in a request (the variant limit of the service applies too)."""

MAX_FACTORS = 40
"""Most factors of one request (each with at least one level: a variant each)."""


class FactorIn(NulFreeModel):
    """One setting varied one at a time, and its levels."""

    # strict: a JSON "5" is not the level 5, nor true a count.
    model_config = ConfigDict(extra="forbid", strict=True)

    name: str = Field(
        max_length=64,
        description="A campaign setting by its canonical name (e.g. usage_concentration, "
        "s0_distribution, band_per_m, tyre_stiffness_factor); not criteria.",
    )
    levels: list[int | float | str | list[float]] = Field(
        min_length=1,
        max_length=MAX_LEVELS,
        description="Values to try, typed as the setting is: a number, a name "
        "(s0_distribution 'lognormal') or, for band_per_m, a pair [low, high].",
    )


class StudyCreate(CampaignCreate):
    """Body of ``POST /studies``: the baseline as a campaign's body, the factors, a reference."""

    factors: list[FactorIn] = Field(
        min_length=1,
        max_length=MAX_FACTORS,
        description="One-at-a-time variations of the baseline, all with its seed. Factors "
        "that change only the population (usage, mileage, design quantile, population size, "
        "bootstrap) reuse the baseline's simulations.",
    )
    reference_campaign_id: int | None = Field(
        None,
        description="A succeeded campaign with the same β and criteria: every variant "
        "reports its design customer's life ratio to it.",
    )

    def study_fields(self) -> dict[str, Any]:
        """Return `roadload_service.studies.service.prepare_study`'s arguments but settings."""
        fields = self.campaign_fields()
        fields.pop("name")
        fields["factors"] = [f.model_dump() for f in self.factors]
        return fields


class StudyOut(BaseModel):
    """A study: its inputs, its plan and its job's status."""

    id: int
    name: str
    owner_id: int
    owner_name: str | None = Field(description="The owner's user name.")
    job_id: int | None
    status: str = Field(description="queued, running, succeeded, failed or cancelled.")
    progress: float = Field(ge=0, le=1)
    eta_s: float | None
    error: str | None
    attempts: int
    cancel_requested: bool
    profiles_done: int = Field(
        description="Simulated profiles stored, over every simulating variant."
    )
    profiles_total: int
    variants_total: int = Field(description="The baseline and one variant per level.")
    variants_simulating: int = Field(
        description="Variants that simulate (the others reuse the baseline's simulations)."
    )
    region: str
    region_id: int
    dataset_version_id: int
    dataset_version_number: int
    vehicle_id: int | None
    vehicle: dict[str, Any] = Field(
        description="The base vehicle (before the overrides and the vehicle factors)."
    )
    vehicle_overrides: dict[str, Any]
    settings: dict[str, Any] = Field(description="The baseline's resolved settings.")
    seed: int
    factors: list[dict[str, Any]] = Field(
        description="The factors, each level typed as its setting (a pair as a list)."
    )
    plan: dict[str, Any] = Field(
        description="Every variant: index, factor, level, label, simulates, settings."
    )
    reference_campaign_id: int | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


class StudyList(BaseModel):
    """A page of studies, newest first."""

    items: list[StudyOut]
    total: int
    limit: int
    offset: int
