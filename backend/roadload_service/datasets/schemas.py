"""Request and response bodies of the region and dataset-version endpoints.

Datasets travel in the layout and units of reference_campaign.json: ``road_types`` (per road
type ``S0_mean``/``S0_std`` in m³, ``theta_mean``/``theta_std``, ``speed_mean``/``speed_std``
in km/h), ``usage_percent`` (per road type and payload ``"0%"``, ``"50%"``, ``"100%"``, percent
of mileage, summing to 100), ``surveyed_customers`` and optionally ``survey_rows``
(respondents × 15 percentages in situation order).
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from roadload_service.api.text import NulFreeModel

_DATASET_DOC = "One region of reference_campaign.json (keys and units as there)."


class RegionCreate(NulFreeModel):
    """A new region with its first dataset version."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_. -]+$")
    description: str = Field(default="", max_length=10_000)
    dataset: dict[str, Any] = Field(description=_DATASET_DOC)
    reason: str = Field(default="initial version", min_length=1, max_length=10_000)
    source: str = Field(default="", max_length=10_000)


class VersionCreate(NulFreeModel):
    """A new dataset version of a region."""

    model_config = ConfigDict(extra="forbid")

    reason: str = Field(min_length=1, max_length=10_000, description="Why the data changed.")
    source: str = Field(default="", max_length=10_000, description="Provenance of the numbers.")
    dataset: dict[str, Any] = Field(description=_DATASET_DOC)


class RegionOut(BaseModel):
    """A region and the number of its newest version."""

    id: int
    name: str
    description: str
    created_at: datetime
    latest_version: int | None


class RegionList(BaseModel):
    """A page of regions."""

    items: list[RegionOut]
    total: int
    limit: int
    offset: int


class VersionOut(BaseModel):
    """A dataset version's metadata."""

    model_config = ConfigDict(from_attributes=True)

    id: int
    region_id: int
    number: int
    parent_id: int | None
    author_id: int | None
    author_name: str | None = Field(description="The author's user name; null for the seed.")
    reason: str
    source: str
    surveyed_customers: int
    survey_respondents: int | None
    survey_sha256: str | None
    created_at: datetime


class VersionDetail(VersionOut):
    """A version with its tables (survey rows: see the export and survey endpoints)."""

    dataset: dict[str, Any]


class VersionList(BaseModel):
    """A page of versions, newest first."""

    items: list[VersionOut]
    total: int
    limit: int
    offset: int


class FieldChangeOut(BaseModel):
    """One differing field, by its dotted path in the reference layout."""

    field: str
    old: Any
    new: Any


class VersionDiff(BaseModel):
    """The fields that differ from version `from_number` to `to_number`."""

    region_id: int
    from_number: int
    to_number: int
    changes: list[FieldChangeOut]


class VersionExport(BaseModel):
    """A version as exported, and accepted back by the JSON import."""

    region: str
    number: int | None = None
    reason: str | None = None
    source: str = ""
    created_at: datetime | None = None
    dataset: dict[str, Any] = Field(description=_DATASET_DOC + " Survey rows included.")
