"""The dashboard's campaign form against the API's schema: same settings, same defaults.

The form (``static/js/views/campaigns.js``) keeps its own labels and hints, and its own list
of fields with the paper's values prefilled; this test holds that list to the OpenAPI schema
the API derives from the core's settings declaration, so the two cannot drift apart silently
(a new setting without a form field, a changed default, a renamed choice). No browser.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient

from roadload_service.app import create_app
from roadload_service.frontend import frontend_dir
from roadload_service.settings import Settings
from tests.service.campaigns.test_schemas import NOT_SETTINGS

# [name, label, hint, default, kind] rows of MAIN_SETTINGS and ADVANCED_SETTINGS.
ROW = re.compile(r'^\s*\["(\w+)", "[^"]*", "[^"]*", ("[^"]*"|[-+.\deE]+), "(int|float)"\],$')
FORM_ONLY = {"chunk_size"}  # a field of POST /campaigns that is not a setting
BAND = {"band_low": 0, "band_high": 1}  # the two inputs of band_per_m


@pytest.fixture(scope="module")
def schema(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    data = tmp_path_factory.mktemp("settings-form")
    # The schema needs no database: the engine is created but never connected.
    settings = Settings(data_dir=data, database_url=f"sqlite:///{data / 'unused.db'}")
    with TestClient(create_app(settings)) as http:
        yield http.get("/openapi.json").json()["components"]["schemas"]["CampaignCreate"]


def _form_source() -> str:
    return (frontend_dir() / "static" / "js" / "views" / "campaigns.js").read_text("utf-8")


def _number_rows(source: str) -> dict[str, tuple[Any, str]]:
    rows = {}
    for line in source.splitlines():
        m = ROW.match(line)
        if m:
            rows[m[1]] = (json.loads(m[2]), m[3])
    return rows


def _branch(prop: dict[str, Any]) -> dict[str, Any]:
    return next(b for b in prop["anyOf"] if b.get("type") != "null")


def _settings(schema: dict[str, Any]) -> dict[str, dict[str, Any]]:
    # Everything of CampaignCreate but its inputs (region, vehicle, seed, ...) is a setting
    # (tests/service/campaigns/test_schemas.py holds that to the core's declaration).
    return {k: v for k, v in schema["properties"].items() if k not in NOT_SETTINGS}


def test_every_setting_has_its_form_field_and_no_field_is_unknown(schema: dict[str, Any]) -> None:
    source = _form_source()
    rows = _number_rows(source)
    assert len(rows) >= 15, "the form's rows were not found; has their layout changed?"
    settings = _settings(schema)
    numeric = {n for n, p in settings.items() if _branch(p)["type"] in ("integer", "number")}
    in_form = (set(rows) - FORM_ONLY - set(BAND)) | {"band_per_m"}
    assert in_form == numeric | {"band_per_m"}
    # The ones that are not number inputs: the selects of the usage model and of the S0 law,
    # the criteria checkboxes.
    assert set(settings) - numeric == {"band_per_m", "usage_model", "s0_distribution", "criteria"}
    for choice in ("usage_model", "s0_distribution"):
        for option in (
            _branch(settings[choice])["enum"]
            if "anyOf" in settings[choice]
            else (settings[choice]["enum"])
        ):
            assert f'h("option", {{ value: "{option}" }}, "{option}")' in source
    criteria = re.findall(r'^\s*\["(\w+)", "[^"]*"\],$', source.split("CRITERIA = [", 1)[1], re.M)
    choices = _branch(settings["criteria"])["items"]["enum"]
    assert criteria[: len(choices)] == choices
    # The boxes checked at first are the default criteria, the first ones of the list.
    default = settings["criteria"]["default"]
    assert default == choices[: len(default)]
    assert f"checked: i < {len(default)}" in source


def test_the_form_prefills_the_defaults_with_the_right_kind(schema: dict[str, Any]) -> None:
    rows = _number_rows(_form_source())
    settings = _settings(schema)
    for name, (value, kind) in rows.items():
        if name in FORM_ONLY:
            continue
        if name in BAND:
            prop = settings["band_per_m"]
            assert value == prop["default"][BAND[name]], name
            assert kind == "float"
            continue
        prop = settings[name]
        # A blank field sends nothing: the server's default (e.g. the survey size).
        assert value == prop.get("default", ""), name
        assert kind == {"integer": "int", "number": "float"}[_branch(prop)["type"]], name
