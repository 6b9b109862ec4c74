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
)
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
