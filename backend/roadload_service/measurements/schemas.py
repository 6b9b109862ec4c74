"""Request metadata and response bodies of the measurement endpoints."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, computed_field

from roadload_service.api.text import NulFreeModel
from roadload_service.measurements.metadata import RoadType
from roadload_service.measurements.parsing import proposed_channel_map


class MeasurementPatch(NulFreeModel):
    """Fields of a measurement that may change after the upload (absent: unchanged)."""

    model_config = ConfigDict(extra="forbid")

    channel_map: dict[str, Any] | None = Field(
        default=None, description="Role → channel map (null removes it: default names)."
    )
    region: str | int | None = Field(default=None, description="Region name or id.")
    road_type: RoadType | None = None
    notes: str | None = Field(default=None, max_length=10_000)
    channel_map_from: int | None = Field(
        default=None,
        description="Copy the channel map of this recording (checked against this file).",
    )


class ChannelOut(BaseModel):
    """A channel the reader found: its name, SI unit, unit in the file and dimension."""

    name: str
    unit: str
    original_unit: str
    dimension: str | None


class DialectOut(BaseModel):
    """How a CSV file was split: the delimiter and decimal mark used, and which were guessed."""

    delimiter: str
    decimal: str
    guessed: list[Literal["delimiter", "decimal"]]


class DetectedOut(BaseModel):
    """What the readers found in the file."""

    format: str
    time_channel: str | None
    n_samples: int
    sample_rate_hz: float
    duration_s: float
    uniform: bool
    channels: list[ChannelOut]
    csv: DialectOut | None = Field(default=None, description="CSV only (null for MDF4).")


class MeasurementOut(BaseModel):
    """A stored measurement file and what its parsing found."""

    model_config = ConfigDict(from_attributes=True)

    id: int
    owner_id: int
    owner_name: str | None = Field(description="The owner's user name.")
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

    @computed_field(  # type: ignore[prop-decorator]
        description="Role → channel map the channel names and units suggest (null: none fits)."
    )
    @property
    def proposed_channel_map(self) -> dict[str, Any] | None:
        """Return the proposal of `parsing.proposed_channel_map` for the detected channels."""
        if self.detected is None:
            return None
        return proposed_channel_map(self.detected.model_dump())


class MeasurementList(BaseModel):
    """A page of measurements, newest first."""

    items: list[MeasurementOut]
    total: int
    limit: int
    offset: int
