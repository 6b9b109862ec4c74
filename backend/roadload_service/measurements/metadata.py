"""The upload's ``metadata`` form field: what the parser and the endpoints both read.

Its own module so that `roadload_service.measurements.parsing` (which reads it) and
`roadload_service.measurements.schemas` (whose response proposes a channel map through the
parser) import it without importing each other.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import ConfigDict, Field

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
    delimiter: str | None = Field(
        default=None,
        min_length=1,
        max_length=1,
        description="CSV field separator (default: guessed from the content: , ; tab |).",
    )
    decimal: Literal[".", ","] | None = Field(
        default=None, description="CSV decimal mark (default: guessed from the content)."
    )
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
