"""Request metadata and response bodies of the measurement endpoints."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from roadload import ROAD_TYPES
from roadload_service.api.text import NulFreeModel

RoadType = Literal["city", "country", "highway", "mountain", "off_road"]
assert set(RoadType.__args__) == set(ROAD_TYPES)  # type: ignore[attr-defined]


class MeasurementMetadata(NulFreeModel):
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
    # How to read the file (CSV only; MDF4 files carry their own time base and units).
    delimiter: str = Field(
        default=",", min_length=1, max_length=1, description="CSV field separator."
    )
    decimal: Literal[".", ","] = Field(default=".", description="CSV decimal mark.")
    sample_rate_hz: float | None = Field(
        default=None, gt=0, description="Sample rate of a CSV file without a time column, Hz."
    )
    time_channel: str | None = Field(
        default=None,
        max_length=255,
        description="Time column of a CSV file (default: time, time_s, t or the first in s/ms).",
    )
    channel_map: dict[str, Any] | None = Field(
        default=None,
        description=(
            'Role → channel, e.g. {"speed": "speed_kmh", "suspension_travel": '
            '{"channel": "trav", "unit": "mm", "invert": true}}; checked '
            "against the file's channels (422 when a channel is missing or of the wrong kind)."
        ),
    )


class MeasurementPatch(NulFreeModel):
    """Fields of a measurement that may change after the upload (absent: unchanged)."""

    model_config = ConfigDict(extra="forbid")

    channel_map: dict[str, Any] | None = Field(
        default=None, description="Role → channel map (null removes it: default names)."
    )
    region: str | int | None = Field(default=None, description="Region name or id.")
    road_type: RoadType | None = None
    notes: str | None = Field(default=None, max_length=10_000)


class ChannelOut(BaseModel):
    """A channel the reader found: its name, SI unit, unit in the file and dimension."""

    name: str
    unit: str
    original_unit: str
    dimension: str | None


class DetectedOut(BaseModel):
    """What the readers found in the file."""

    format: str
    time_channel: str | None
    n_samples: int
    sample_rate_hz: float
    duration_s: float
    uniform: bool
    channels: list[ChannelOut]


class MeasurementOut(BaseModel):
    """A stored measurement file and what its parsing found."""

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
    read_options: dict[str, Any] | None = Field(
        description="delimiter, decimal, sample_rate_hz, time_channel as given at upload."
    )
    detected: DetectedOut | None = Field(
        validation_alias="summary",
        description="Channels, units, rate and duration (null: stored before parsing).",
    )
    channel_map: dict[str, Any] | None
    created_at: datetime


class MeasurementList(BaseModel):
    """A page of measurements, newest first."""

    items: list[MeasurementOut]
    total: int
    limit: int
    offset: int
