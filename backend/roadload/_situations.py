"""Elementary life situations: 5 road types × 3 payloads, always in road-type-major order."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

ROAD_TYPES: Final[tuple[str, ...]] = ("city", "country", "highway", "mountain", "off_road")
PAYLOADS: Final[tuple[str, ...]] = ("0%", "50%", "100%")
CRITERIA: Final[tuple[str, ...]] = (
    "sprung_acceleration",
    "unsprung_acceleration",
    "suspension_travel",
    "tyre_force",
    "suspension_force",
)
"""Pseudo-damage criteria a campaign can count, all quarter-car outputs.

Their units are in ``roadload._quarter_car.OUTPUT_UNITS``; a criterion's damage is in its unit to
the power β (N^β for the two forces). New ones go at the end: the first ones are the defaults and
the dashboard's first checkboxes.
"""
DEFAULT_CRITERIA: Final[tuple[str, ...]] = ("sprung_acceleration", "unsprung_acceleration")


@dataclass(frozen=True, slots=True)
class Situation:
    """One elementary life situation (ELS).

    Attributes
    ----------
    road_type : str
        One of `ROAD_TYPES`.
    payload : str
        One of `PAYLOADS` ("0%", "50%", "100%").
    """

    road_type: str
    payload: str

    @property
    def key(self) -> str:
        """Return the column name used in survey CSV files, e.g. ``"city:0%"``."""
        return f"{self.road_type}:{self.payload}"


SITUATIONS: Final[tuple[Situation, ...]] = tuple(
    Situation(road, payload) for road in ROAD_TYPES for payload in PAYLOADS
)
N_SITUATIONS: Final[int] = len(SITUATIONS)
