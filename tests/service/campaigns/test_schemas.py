"""The campaign request schema is derived from the core's settings declaration.

`roadload.declared_settings` (the field metadata of `roadload.CampaignSettings`) is the one
list of settings: the OpenAPI schema shows each with its type, bounds, default and help, and
nothing else is a setting. A setting declared in the core appears here without an edit.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

import roadload
from roadload import DeclaredSetting, SettingInfo
from roadload_service.campaigns.schemas import CAMPAIGN_SETTING_NAMES, settings_model
from tests.service.api.conftest import Actor, StrictClient, assert_problem

API = "/api/v1"

# What POST /campaigns takes besides the settings (declared in campaigns/schemas.py).
NOT_SETTINGS = {
    "region_id",
    "region",
    "dataset_version_id",
    "vehicle_id",
    "vehicle_overrides",
    "seed",
    "name",
    "chunk_size",
}
JSON_TYPES = {
    "int": "integer",
    "float": "number",
    "float_pair": "array",
    "choice": "string",
    "names": "array",
}
BOUND_KEYS = {"ge": "minimum", "gt": "exclusiveMinimum", "le": "maximum", "lt": "exclusiveMaximum"}


def _json(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def assert_property_declares(prop: dict[str, Any], s: DeclaredSetting) -> None:
    """Check one schema property against the setting's declaration."""
    branches = [b for b in prop["anyOf"] if b.get("type") != "null"]
    assert len(branches) == 1 and len(prop["anyOf"]) == 2, prop  # T or null (= the default)
    branch = branches[0]
    assert branch["type"] == JSON_TYPES[s.info.kind], s.name
    numbers = branch.get("items", {}) if s.info.kind == "float_pair" else branch
    for attr, key in BOUND_KEYS.items():
        assert numbers.get(key) == getattr(s.info, attr), (s.name, key)
    if s.info.kind == "float_pair":
        assert (branch["minItems"], branch["maxItems"]) == (2, 2)
    if s.info.kind == "choice":
        assert branch["enum"] == list(s.info.choices)
    if s.info.kind == "names":
        assert branch["items"]["enum"] == list(s.info.choices) and branch["uniqueItems"]
    # (FastAPI leaves out a null default.)
    assert prop.get("default") == _json(s.default), s.name
    assert prop["description"].startswith(s.info.described()), s.name
    if s.default is None:
        assert str(s.info.none_means) in prop["description"]


def test_openapi_shows_every_declared_setting_and_no_other(client: StrictClient) -> None:
    doc = client.get("/openapi.json").json()
    props = doc["components"]["schemas"]["CampaignCreate"]["properties"]
    declared = roadload.declared_settings()
    assert CAMPAIGN_SETTING_NAMES == tuple(
        f.name for f in dataclasses.fields(roadload.CampaignSettings)
    )
    assert set(props) - NOT_SETTINGS == {s.name for s in declared}
    for s in declared:
        assert_property_declares(props[s.name], s)


def _outside(s: DeclaredSetting) -> list[Any]:
    """Values on the wrong side of each declared bound, of the right JSON type."""
    step = 1 if s.info.kind == "int" else 1e-6
    values = [
        b - step if attr == "ge" else b + step if attr == "le" else b
        for attr in ("ge", "gt", "le", "lt")
        if (b := getattr(s.info, attr)) is not None
    ]
    if s.info.kind == "int":
        return [int(v) for v in values]
    if s.info.kind == "float_pair":
        return [[float(v), 1.0] for v in values]
    return [float(v) for v in values]


@pytest.mark.parametrize(
    "s", [s for s in roadload.declared_settings() if _outside(s)], ids=lambda s: s.name
)
def test_the_schema_bounds_are_enforced_with_the_library_message(
    s: DeclaredSetting, client: StrictClient, engineer: Actor
) -> None:
    for value in _outside(s):
        response = client.post(
            f"{API}/campaigns", json={"region": "A", s.name: value}, headers=engineer.headers
        )
        # The library's sentence ("<name> must be <requirement> (got …)"), the CLI's too.
        assert_problem(response, 422, f"{s.name} must be")


def test_a_setting_declared_in_the_core_gets_its_field() -> None:
    # What the study issue will do: declare a field with its SettingInfo, nothing else.
    @dataclasses.dataclass(frozen=True)
    class Extended(roadload.CampaignSettings):
        road_grip: float = dataclasses.field(
            default=0.7,
            metadata={
                roadload.SETTING_INFO_KEY: SettingInfo("tyre-road grip", "float", gt=0, le=1)
            },
        )

    declared = roadload.declared_settings(Extended)
    model = settings_model(declared, name="ExtendedSettingsIn")
    schema = model.model_json_schema()
    assert set(schema["properties"]) == {s.name for s in declared}
    assert_property_declares(schema["properties"]["road_grip"], declared[-1])
    body = model.model_validate({"road_grip": 0.5, "simulations_per_situation": 3})
    assert body.settings_overrides() == {"road_grip": 0.5, "simulations_per_situation": 3}
    assert Extended.from_dict(body.settings_overrides()).road_grip == 0.5
