"""Request metadata and response bodies of the measurement endpoints."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from roadload import ROAD_TYPES

RoadType = Literal["city", "country", "highway", "mountain", "off_road"]
assert set(RoadType.__args__) == set(ROAD_TYPES)  # type: ignore[attr-defined]


class MeasurementMetadata(BaseModel):
    """The JSON ``metadata`` form field of an upload."""

    model_config = ConfigDict(extra="forbid")

    region: str | int | None = Field(
        default=None, description="Region name or id the measurement was recorded in."
    )
    road_type: RoadType | None = None
    format: Literal["csv", "mdf"] | None = Field(
        default=None, description="Defaults from the extension: .csv → csv, .mf4/.mdf → mdf."
    )
    notes: str = Field(default="", max_length=10_000)


class MeasurementOut(BaseModel):
    """A stored measurement file (not parsed yet)."""

    model_config = ConfigDict(from_attributes=True)

    id: int
    owner_id: int
    original_filename: str
    sha256: str
    size_bytes: int
    format: str
    region_id: int | None
    road_type: str | None
    notes: str
    created_at: datetime


class MeasurementList(BaseModel):
    """A page of measurements, newest first."""

    items: list[MeasurementOut]
    total: int
    limit: int
    offset: int
