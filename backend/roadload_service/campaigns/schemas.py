"""Request and response bodies of campaigns, drill-down, plots and comparisons.

Requests forbid unknown members, so a misspelt setting is a 422 instead of a silently ignored
default. Responses are allow-lists: a table row never reaches a client by accident.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime
from typing import TYPE_CHECKING, Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field, create_model

from roadload import DeclaredSetting, declared_settings
from roadload_service.api.text import NulFreeModel

CAMPAIGN_SETTING_NAMES: tuple[str, ...] = tuple(s.name for s in declared_settings())
"""Every `roadload.CampaignSettings` field, in its order (from the core's declaration)."""

_PYTHON_TYPES: dict[str, Any] = {
    "int": int,
    "float": float,
    "float_pair": list[float],
    "choice": str,
    "names": list[str],
}


def _json_value(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _setting_schema(s: DeclaredSetting) -> dict[str, Any]:
    """Return what the JSON schema of setting ``s`` adds to its type: bounds, choices, sizes."""
    info = s.info
    bounds = {
        key: bound
        for key, bound in (
            ("minimum", info.ge),
            ("exclusiveMinimum", info.gt),
            ("maximum", info.le),
            ("exclusiveMaximum", info.lt),
        )
        if bound is not None
    }
    if info.kind in ("int", "float"):
        return bounds
    if info.kind == "float_pair":
        return {"items": bounds, "minItems": 2, "maxItems": 2}
    if info.kind == "choice":
        return {"enum": list(info.choices)}
    return {"items": {"enum": list(info.choices)}, "minItems": 1, "uniqueItems": True}


def _setting_field(s: DeclaredSetting) -> tuple[Any, Any]:
    """Return the (type, FieldInfo) of setting ``s`` in the request body.

    The type is checked by pydantic (strictly); the ranges only documented in the schema and
    checked by `roadload.CampaignSettings` itself, so a bad value gets the library's message,
    the one the CLI prints. ``null`` means the default, as leaving the setting out does.
    """
    shown: Any = s.info.none_means if s.default is None else _json_value(s.default)
    if s.info.kind == "names":
        shown = ", ".join(s.default)

    def schema(js: dict[str, Any]) -> None:
        extra = _setting_schema(s)
        # pydantic renders "T | None" as anyOf [T, null]: the bounds go to the T branch.
        for branch in js.get("anyOf", []):
            if branch.get("type") != "null":
                branch.setdefault("items", {}).update(extra.pop("items", {}))
                branch.update(extra)
                if not branch["items"]:
                    del branch["items"]
        js["default"] = _json_value(s.default)

    return (
        _PYTHON_TYPES[s.info.kind] | None,
        Field(
            None,
            description=f"{s.info.described()}. Default: {shown}.",
            json_schema_extra=schema,
        ),
    )


class _CampaignSettingsFields(NulFreeModel):
    """The campaign settings of METHOD.md by their canonical names; all optional.

    The fields are those of `roadload.declared_settings` (added by `settings_model`). Types are
    checked here, ranges by `roadload.CampaignSettings` itself, so a bad value gets the
    library's message (the same one the CLI prints).
    """

    # strict: a JSON true is not the seed 1, nor "4" four simulations, nor 2.0 a count.
    model_config = ConfigDict(extra="forbid", strict=True)

    setting_names: ClassVar[tuple[str, ...]] = ()
    """The fields that are campaign settings (`settings_model` sets them)."""

    def settings_overrides(self) -> dict[str, Any]:
        """Return the settings the client gave (explicit nulls of optional settings dropped)."""
        given = self.model_dump(include=set(self.setting_names), exclude_unset=True)
        # null means "the default" for every setting; CampaignSettings would reject None for
        # most of them with a confusing type message.
        return {k: v for k, v in given.items() if v is not None}


def settings_model(
    declared: Sequence[DeclaredSetting], name: str = "CampaignSettingsIn"
) -> type[_CampaignSettingsFields]:
    """Return the request model of the settings ``declared``, one optional field each.

    Parameters
    ----------
    declared : sequence of roadload.DeclaredSetting
        Normally `roadload.declared_settings()`; a test passes an extended declaration.
    name : str
        The model's name (its OpenAPI component).
    """
    fields: dict[str, Any] = {s.name: _setting_field(s) for s in declared}
    model = create_model(
        name,
        __base__=_CampaignSettingsFields,
        __doc__=_CampaignSettingsFields.__doc__,
        __module__=__name__,
        **fields,
    )
    model.setting_names = tuple(s.name for s in declared)
    return model


if TYPE_CHECKING:
    # Type checkers see the fixed part; the settings' fields exist at run time only.
    CampaignSettingsIn = _CampaignSettingsFields
else:
    CampaignSettingsIn = settings_model(declared_settings())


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

    def campaign_fields(self) -> dict[str, Any]:
        """Return the fields that are not settings, by name (`create_campaign`'s arguments)."""
        return {name: value for name, value in self if name not in self.setting_names}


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
    owner_name: str | None = Field(description="The owner's user name.")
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


class SimulationRoadOut(BaseModel):
    """One of the k roads a simulated customer drove in a situation (k > 1): its draws."""

    road: int = Field(description="Road index, 0..k−1: the `road` of the road download.")
    s0_m3: float = Field(description="Drawn S0 of this road, m³.")
    theta: float = Field(description="Drawn θ of this road.")


class SimulationOut(BaseModel):
    """One simulated profile: customer s in situation j, its draws and its damage.

    With ``roads_per_situation`` k > 1 the profile is the situation's k roads of L / k each:
    ``s0_m3`` and ``theta`` are road 0's (the road downloaded without a ``road`` parameter),
    ``roads`` gives every road's, and ``damage`` is their sum. With k = 1 there is no
    ``roads`` member (the response leaves it out).
    """

    s: int = Field(description="Simulated-customer index, 0-based.")
    situation: int = Field(description="Situation index j, 0-based, road type major.")
    road_type: str
    payload: str
    s0_m3: float = Field(description="Drawn S0, m³ (road 0's when k > 1).")
    theta: float = Field(description="Drawn θ (road 0's when k > 1).")
    speed_kmh: float = Field(description="Drawn mean speed, km/h (shared by the k roads).")
    damage: float = Field(
        description="Pseudo-damage of the profile (length L; with k > 1 the sum of its roads')."
    )
    roads: list[SimulationRoadOut] | None = Field(
        None,
        description="Only with roads_per_situation k > 1: the draws of each of the k roads, "
        "by road index.",
    )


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
