"""Request and response bodies of proving-ground schedules.

Requests forbid unknown members and are strict (a JSON ``"5"`` is not a speed); what needs the
campaign or the database to judge (a road's spec, an estimation, a criterion's weight) is
checked by `roadload_service.schedules.service.prepare_schedule`, which names the field as
``events[i].road``. Responses are allow-lists.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from roadload_service.api.text import NulFreeModel

MAX_EVENTS = 50
"""Most events of one schedule (each is a quarter-car simulation of its road in the worker)."""

MAX_SLOPES = 10
"""Most Basquin slopes of one schedule."""

MAX_SLOPE = 20.0
"""Largest Basquin slope accepted: beyond it Δ^β overflows float64 for ranges above ~10³⁵."""

Payload = Literal["0%", "50%", "100%"]


class EventIn(NulFreeModel):
    """One proving-ground event: a road driven at a speed and payload, and its cost per lap."""

    model_config = ConfigDict(extra="forbid", strict=True)

    name: str = Field(
        min_length=1,
        max_length=64,
        description="Letters, digits, _ . - (unique within the schedule).",
    )
    road: str = Field(
        min_length=1,
        max_length=64,
        description="An ISO 8608 road CLASS[:length_km[:seed]] (e.g. 'C:2:7'), or "
        "'estimation:<id>', the profile of an accepted road estimation. No file paths.",
    )
    speed_kmh: float = Field(gt=0, le=300, description="Speed of every lap, km/h.")
    payload: Payload | None = Field(None, description="Default: 50%.")
    lap_km: float | None = Field(
        None, gt=0, le=10_000, description="Cost of one lap, km (default: the road's length)."
    )


class ScheduleCreate(NulFreeModel):
    """Body of ``POST /schedules``: a succeeded campaign, a target and the events."""

    model_config = ConfigDict(extra="forbid", strict=True)

    campaign_id: int = Field(
        ge=1, lt=2**31, description="A succeeded campaign whose result has load spectra."
    )
    target: Literal["customer", "envelope"] = Field(
        "customer",
        description="customer: the virtual customer at the design quantile of the first "
        "criterion (all its criteria); envelope: each criterion's own quantile.",
    )
    quantile: float | None = Field(
        None, gt=0, lt=1, description="Default: the campaign's design quantile."
    )
    slopes: list[float] | None = Field(
        None,
        max_length=MAX_SLOPES,
        description="Basquin slopes matched from the spectra besides the campaign's β, each "
        "in (0, 20] (default 3, 6, 9; [] for the campaign's β alone).",
    )
    weights: dict[str, float] | None = Field(
        None,
        max_length=16,
        description="{criterion: weight > 0} of the least squares in log damage (default 1).",
    )
    events: list[EventIn] = Field(min_length=1, max_length=MAX_EVENTS)
    name: str = Field("", max_length=128)


class ScheduleOut(BaseModel):
    """A schedule: its request and its job's status."""

    id: int
    name: str
    owner_id: int
    owner_name: str | None = Field(description="The owner's user name.")
    campaign_id: int | None = Field(description="None once the campaign was deleted.")
    job_id: int | None
    status: str = Field(description="queued, running, succeeded, failed or cancelled.")
    progress: float = Field(ge=0, le=1)
    error: str | None
    attempts: int
    cancel_requested: bool
    target: str
    quantile: float | None
    slopes: list[float] | None = Field(description="As submitted; None: 3, 6 and 9.")
    weights: dict[str, float] | None
    events: list[dict[str, Any]] = Field(
        description="Each event as checked: name, road, speed_kmh, payload, lap_km."
    )
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


class ScheduleList(BaseModel):
    """A page of schedules, newest first."""

    items: list[ScheduleOut]
    total: int
    limit: int
    offset: int
