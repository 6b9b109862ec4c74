"""Sensitivity studies (roadload._study): plans, variants, ratios, the document."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from roadload import (
    DEFAULT_VEHICLE,
    CampaignSettings,
    StudyError,
    StudyPlan,
    factor_from_dict,
    parse_factor,
    plan_study,
    preset_factors,
    reference_region,
    run_campaign,
    run_study,
)

SMALL = CampaignSettings(
    simulations_per_situation=3,
    profile_length_km=1.0,
    virtual_customers=300,
    bootstrap_replicates=100,
)
SEED = 5


@pytest.fixture(scope="module")
def region_a():
    return reference_region("A")


@pytest.fixture(scope="module")
def study(region_a):
    factors = [
        parse_factor(text)
        for text in (
            "usage_concentration=5,100",
            "tyre_stiffness_factor=1.25",
            "mileage_km=100000",
            "s0_scale=2",
            "theta_min=0.2",
        )
    ]
    return run_study(region_a, DEFAULT_VEHICLE, SMALL, SEED, factors)


def _row(study, label):
    return next(r for r in study.document["factors"] if r["label"] == label)


# -- factors -------------------------------------------------------------------------------
def test_parse_factor_types_levels_as_the_setting_takes_them():
    assert parse_factor("usage_concentration=5,100").levels == (5.0, 100.0)
    assert parse_factor("roads_per_situation=8").levels == (8,)
    assert parse_factor("s0_distribution=lognormal,gamma").levels == ("lognormal", "gamma")
    assert parse_factor("band_per_m=0.01:5").levels == ((0.01, 5.0),)
    # The API's JSON form: a pair as a list, a whole float for a count.
    assert factor_from_dict({"name": "band_per_m", "levels": [[0.01, 5]]}).levels == ((0.01, 5.0),)
    assert factor_from_dict({"name": "roads_per_situation", "levels": [4.0]}).levels == (4,)


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("nonsense=1", "not a campaign setting"),
        ("criteria=sprung_acceleration", "cannot be varied"),
        ("theta_min", "NAME=LEVEL"),
        ("theta_min=abc", "not a number"),
        ("band_per_m=0.01", "LOW:HIGH"),
        ("theta_min=0.1,0.1", "repeated"),
    ],
)
def test_parse_factor_refuses_with_the_reason(text, words):
    with pytest.raises(StudyError, match=words):
        parse_factor(text)


def test_plan_refuses_a_bad_level_naming_factor_and_level(region_a):
    with pytest.raises(StudyError, match=r"theta_min=-1\.0: theta_min must be"):
        plan_study(region_a, DEFAULT_VEHICLE, SMALL, 1, [parse_factor("theta_min=-1")])
    with pytest.raises(StudyError, match="given twice"):
        plan_study(
            region_a,
            DEFAULT_VEHICLE,
            SMALL,
            1,
            [parse_factor("theta_min=0.1"), parse_factor("theta_min=0.3")],
        )
    with pytest.raises(StudyError, match="at least one factor"):
        plan_study(region_a, DEFAULT_VEHICLE, SMALL, 1, [])


def test_presets_parse_and_plan(region_a):
    # 2 km: the paper preset's 8 roads per situation need L / 8 >= one 200 m section.
    settings = dataclasses.replace(SMALL, profile_length_km=2.0)
    for name in ("paper_assumptions", "vehicle_10_percent"):
        plan = plan_study(region_a, DEFAULT_VEHICLE, settings, 1, preset_factors(name))
        assert plan.baseline.factor is None and len(plan.variants) > 1
    with pytest.raises(StudyError, match="unknown preset"):
        preset_factors("nope")


def test_population_only_variants_and_equal_levels_reuse_the_baseline(region_a):
    plan = plan_study(
        region_a,
        DEFAULT_VEHICLE,
        SMALL,
        1,
        [
            parse_factor("usage_concentration=5"),
            parse_factor("design_quantile=0.9"),
            parse_factor("theta_min=0.2,0.3"),  # 0.2 is the baseline's value
            parse_factor("tyre_stiffness_factor=1.25"),
        ],
    )
    assert [v.simulates for v in plan.variants] == [True, False, False, False, True, True]
    assert plan.profiles() == 3 * 15 * 3


def test_plan_round_trips_through_its_json(region_a):
    factors = [parse_factor("band_per_m=0.01:5"), parse_factor("s0_distribution=gamma")]
    plan = plan_study(region_a, DEFAULT_VEHICLE, SMALL, 9, factors)
    stored = json.loads(json.dumps(plan.to_dict()))
    again = StudyPlan.from_dict(stored, region_a, DEFAULT_VEHICLE)
    assert again.to_dict() == plan.to_dict()


# -- the variants are campaigns --------------------------------------------------------------
def test_a_variant_is_the_campaign_of_its_settings(region_a, study):
    # The check: the tyre factor 1.25 in a study gives exactly the quantiles of a
    # campaign run with that setting and the same seed.
    variant = next(v for v in study.plan.variants if v.factor == "tyre_stiffness_factor")
    alone = run_campaign(
        region_a, DEFAULT_VEHICLE, dataclasses.replace(SMALL, tyre_stiffness_factor=1.25), SEED
    )
    mine = study.results[variant.index]
    assert mine.quantiles == alone.quantiles
    for c in SMALL.criteria:
        np.testing.assert_array_equal(mine.customers[c], alone.customers[c])
        assert mine.design_quantile_interval[c] == alone.design_quantile_interval[c]


def test_a_population_only_variant_is_its_campaign_too(region_a, study):
    variant = next(
        v for v in study.plan.variants if v.factor == "usage_concentration" and v.level == 5.0
    )
    assert not variant.simulates
    alone = run_campaign(
        region_a, DEFAULT_VEHICLE, dataclasses.replace(SMALL, usage_concentration=5.0), SEED
    )
    mine = study.results[variant.index]
    for c in SMALL.criteria:
        np.testing.assert_array_equal(
            mine.simulations.damage[c], study.results[0].simulations.damage[c]
        )
        np.testing.assert_array_equal(mine.customers[c], alone.customers[c])


# -- ratios ------------------------------------------------------------------------------------
def test_mileage_ratio_is_exact_and_its_interval_degenerate(study):
    # Damage scales with distance: every replicate's ratio is exactly 100 000 / 200 000.
    row = _row(study, "mileage_km=100000")
    for c, r in row["ratio"].items():
        assert r["value"] == pytest.approx(0.5, rel=1e-12)
        assert r["low"] == pytest.approx(0.5, rel=1e-12)
        assert r["high"] == pytest.approx(0.5, rel=1e-12)
        assert r["paired"]
        assert row["elasticity"][c] == pytest.approx(1.0, rel=1e-12)


def test_s0_scale_ratio_is_its_cube_at_beta_6(study):
    # Heights scale by sqrt(2), each range by sqrt(2), Δ^6 by 8; float32 heights: 1e-5.
    row = _row(study, "s0_scale=2")
    for c, r in row["ratio"].items():
        assert r["value"] == pytest.approx(8.0, rel=1e-5)
        assert row["elasticity"][c] == pytest.approx(3.0, rel=1e-5)


def test_a_level_equal_to_the_baseline_gives_ratio_one(study):
    row = _row(study, "theta_min=0.2")
    assert not row["simulates"]
    for r in row["ratio"].values():
        assert r["value"] == 1.0 and r["low"] == 1.0 and r["high"] == 1.0
    assert all(e is None for e in row["elasticity"].values())  # x1 == x0: no secant


def test_paired_interval_is_narrower_than_the_campaigns_own(study):
    # Common random numbers: the tyre variant's ratio interval is much narrower than the ratio
    # of the two campaigns' own intervals would allow (their widths add in log).
    row = _row(study, "tyre_stiffness_factor=1.25")
    base = study.document["baseline"]["design_quantile_interval"]
    for c, r in row["ratio"].items():
        own = row["design_quantile_interval"][c]
        unpaired = math.log(own["high"] / own["low"]) + math.log(base[c]["high"] / base[c]["low"])
        assert r["low"] <= r["value"] <= r["high"]
        assert math.log(r["high"] / r["low"]) < 0.5 * unpaired


def test_ranking_orders_factors_by_their_largest_log_ratio(study):
    doc = study.document
    for c, names in doc["ranking"].items():
        effect = {}
        for row in doc["factors"]:
            e = abs(math.log(row["ratio"][c]["value"]))
            effect[row["name"]] = max(effect.get(row["name"], 0.0), e)
        assert names == sorted(effect, key=lambda n: (-effect[n], n))
        assert names[0] == "s0_scale"  # ×8 beats every other factor here


def test_document_layout(study):
    doc = json.loads(json.dumps(study.document))
    assert doc["schema_version"] == 2 and doc["kind"] == "study"
    assert doc["seed"] == SEED and doc["region"] == "A"
    assert set(doc["baseline"]) >= {"quantiles", "design_quantile_interval"}
    for row in doc["factors"]:
        assert set(row) >= {"name", "level", "quantiles", "ratio", "elasticity"}
        for c in SMALL.criteria:
            assert "0.99" in row["quantiles"][c]
            assert set(row["ratio"][c]) >= {"value", "low", "high"}


def test_life_ratio_to_a_reference(region_a, study):
    # Against the study's own baseline as reference: the baseline's life ratio is 1, and a
    # variant's is the inverse of its damage ratio (same mileage), paired.
    reference = study.results[0]
    from roadload import study_document

    doc = study_document(study.plan, study.results, reference=reference)
    for r in doc["baseline"]["life_ratio_to_reference"].values():
        assert r["value"] == 1.0 and r["paired"]
    row = next(r for r in doc["factors"] if r["label"] == "tyre_stiffness_factor=1.25")
    for c, r in row["life_ratio_to_reference"].items():
        assert r["value"] == pytest.approx(1.0 / row["ratio"][c]["value"], rel=1e-12)
    # The mileage variant's design customer lives as long: damage and mileage halve together.
    row = next(r for r in doc["factors"] if r["label"] == "mileage_km=100000")
    for r in row["life_ratio_to_reference"].values():
        assert r["value"] == pytest.approx(1.0, rel=1e-12)


def test_reference_with_another_beta_is_refused(region_a, study):
    from roadload import study_document

    other = run_campaign(region_a, DEFAULT_VEHICLE, dataclasses.replace(SMALL, basquin_beta=4.0), 1)
    with pytest.raises(StudyError, match="basquin_beta"):
        study_document(study.plan, study.results, reference=other)
