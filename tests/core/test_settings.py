import dataclasses

import pytest

from roadload._settings import (
    SETTING_INFO_KEY,
    CampaignSettings,
    SettingInfo,
    SettingsError,
    declared_settings,
)


def test_defaults_are_the_method_table() -> None:
    s = CampaignSettings()
    assert s.simulations_per_situation == 50
    assert s.profile_length_km == 20
    assert s.virtual_customers is None
    assert s.mileage_km == 200_000
    assert s.speed_correlation == 0.8
    assert s.basquin_beta == 6
    assert s.spatial_step_m == 0.05
    assert s.band_per_m == (0.01, 10.0)
    assert s.section_length_m == 200
    assert s.theta_min == 0.2
    assert s.speed_min_kmh == 5
    assert s.usage_model is None
    assert s.usage_concentration == 20
    assert s.criteria == ("sprung_acceleration", "unsprung_acceleration")
    assert s.design_quantile == 0.99


def test_round_trip_by_canonical_names() -> None:
    s = CampaignSettings(
        simulations_per_situation=7, band_per_m=(0.02, 5.0), criteria=("suspension_travel",)
    )
    d = s.to_dict()
    assert set(d) == {f.name for f in dataclasses.fields(CampaignSettings)}
    assert CampaignSettings.from_dict(d) == s


@pytest.mark.parametrize(
    ("changes", "name"),
    [
        ({"simulations_per_situation": 0}, "simulations_per_situation"),
        ({"simulations_per_situation": 2.5}, "simulations_per_situation"),
        ({"simulations_per_situation": True}, "simulations_per_situation"),
        ({"profile_length_km": float("nan")}, "profile_length_km"),
        ({"profile_length_km": 0.1}, "profile_length_km"),  # shorter than one section
        ({"speed_correlation": 1.5}, "speed_correlation"),
        ({"band_per_m": (1.0, 0.5)}, "band_per_m"),
        ({"band_per_m": (0.01, 20.0)}, "band_per_m"),  # above Nyquist at 0.05 m
        ({"criteria": ("bogus",)}, "criteria"),
        ({"criteria": ()}, "criteria"),
        ({"usage_model": "uniform"}, "usage_model"),
        ({"design_quantile": 1.0}, "design_quantile"),
        ({"theta_min": 0}, "theta_min"),
        ({"virtual_customers": 0}, "virtual_customers"),
    ],
)
def test_bad_values_name_the_setting(changes: dict, name: str) -> None:
    with pytest.raises(SettingsError, match=name):
        CampaignSettings(**changes)


def test_unknown_names_are_refused() -> None:
    with pytest.raises(SettingsError, match="unknown setting"):
        CampaignSettings.from_dict({"simulations": 3})


def test_json_numbers_are_accepted() -> None:
    s = CampaignSettings.from_dict(
        {"simulations_per_situation": 3.0, "mileage_km": 1000, "band_per_m": [0.01, 10]}
    )
    assert s.simulations_per_situation == 3 and isinstance(s.mileage_km, float)


def test_resolution_against_a_dataset() -> None:
    s = CampaignSettings().resolved(surveyed_customers=500, has_survey_rows=False)
    assert s.virtual_customers == 500 and s.usage_model == "dirichlet"
    s = CampaignSettings().resolved(surveyed_customers=500, has_survey_rows=True)
    assert s.usage_model == "survey"
    with pytest.raises(SettingsError, match="survey rows"):
        CampaignSettings(usage_model="survey").resolved(surveyed_customers=5, has_survey_rows=False)


# -- the declaration (field metadata) the API schema and the CLI flags are derived from ----------
def test_every_field_is_declared_with_its_default() -> None:
    declared = declared_settings()
    fields = dataclasses.fields(CampaignSettings)
    assert [s.name for s in declared] == [f.name for f in fields]
    defaults = CampaignSettings()
    for s in declared:
        assert isinstance(s.info, SettingInfo), s.name
        assert s.default == getattr(defaults, s.name), s.name
        assert s.info.help and s.info.help == s.info.help.strip(), s.name
        # None is a default only where the declaration says what it means.
        assert (s.default is None) == (s.info.none_means is not None), s.name


# The messages of the hand-written checks this declaration replaced, kept word for word.
OLD_REQUIREMENTS = {
    "simulations_per_situation": "a whole number >= 1",
    "profile_length_km": "a positive number",
    "virtual_customers": "a whole number >= 1",
    "mileage_km": "a positive number",
    "speed_correlation": "a number in [0, 1]",
    "basquin_beta": "a positive number",
    "spatial_step_m": "a positive number",
    "band_per_m": "two increasing positive numbers",
    "section_length_m": "a number of at least 10 spatial steps",
    "theta_min": "a positive number",
    "speed_min_kmh": "a positive number",
    "usage_model": "one of dirichlet, survey",
    "usage_concentration": "a positive number",
    # The two load criteria (tyre_force, suspension_force) extend the list of names.
    "criteria": (
        "distinct names among sprung_acceleration, unsprung_acceleration, suspension_travel, "
        "tyre_force, suspension_force"
    ),
    "design_quantile": "a number strictly between 0 and 1",
    "bootstrap_replicates": "a whole number from 10 to 100000",
    "confidence_level": "a number strictly between 0 and 1",
}


def test_messages_derived_from_the_bounds_are_the_old_ones() -> None:
    derived = {s.name: s.info.requirement() for s in declared_settings()}
    # Settings declared since (the campaign variants) have no old message to keep.
    assert {name: derived[name] for name in OLD_REQUIREMENTS} == OLD_REQUIREMENTS


def _just_outside(info: SettingInfo) -> list[object]:
    out: list[object] = []
    if info.ge is not None:
        out.append(info.ge - (1 if info.kind == "int" else 1e-9))
    if info.gt is not None:
        out.append(info.gt)
    if info.le is not None:
        out.append(info.le + (1 if info.kind == "int" else 1e-9))
    if info.lt is not None:
        out.append(info.lt)
    return out


@pytest.mark.parametrize("s", declared_settings(), ids=lambda s: s.name)
def test_the_declared_bounds_are_what_validation_enforces(s) -> None:
    # A value on the wrong side of each declared bound is refused, naming the setting.
    for bad in _just_outside(s.info):
        value = (bad, 1.0) if s.info.kind == "float_pair" else bad
        with pytest.raises(SettingsError, match=s.name):
            CampaignSettings(**{s.name: value})
        assert not s.info.accepts(value)
    for bad in ("x", True, float("nan")):
        assert not s.info.accepts(bad), (s.name, bad)
    assert s.info.accepts(s.default)
    for choice in s.info.choices:
        assert s.info.accepts((choice,) if s.info.kind == "names" else choice)


def test_an_extended_declaration_is_read_from_its_fields() -> None:
    @dataclasses.dataclass(frozen=True)
    class Extended(CampaignSettings):
        road_grip: float = dataclasses.field(
            default=0.7, metadata={SETTING_INFO_KEY: SettingInfo("grip", "float", gt=0, le=1)}
        )

    declared = declared_settings(Extended)
    assert [s.name for s in declared][-1] == "road_grip"
    assert declared[-1].default == 0.7
    assert declared[-1].info.requirement() == "a number > 0 and <= 1"
    with pytest.raises(SettingsError, match="road_grip must be a number > 0 and <= 1"):
        Extended(road_grip=1.5)
    assert Extended.from_dict({"road_grip": 1}).road_grip == 1.0
