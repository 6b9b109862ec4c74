import dataclasses

import pytest

from roadload._settings import CampaignSettings, SettingsError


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
