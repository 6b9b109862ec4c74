"""Campaign-variant settings: defaults bit-identical, S0 laws, scales, k roads, vehicle factors."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats

import roadload._campaign as campaign_module
from roadload import (
    DEFAULT_VEHICLE,
    CampaignResult,
    CampaignSettings,
    SettingsError,
    SimulationBlock,
    customer_speeds,
    effective_vehicle,
    reference_region,
    regenerate_road,
    run_campaign,
    simulate_customers,
)
from roadload._campaign import (
    _draw_s0,
    _inverse_positive,
    _quantity_generator,
)
from roadload._quarter_car import simulate
from roadload._rainflow import pseudo_damage
from roadload._road import generate_profile
from roadload._situations import SITUATIONS

SCHEMA2 = Path(__file__).parent / "data" / "schema2"
A = reference_region("A")
B = reference_region("B")
TINY = CampaignSettings(simulations_per_situation=3, profile_length_km=0.4)
CRITERIA = ("sprung_acceleration", "unsprung_acceleration")


# -- the defaults keep every number of commit ae9da7d -------------------------------------------
@pytest.mark.parametrize(
    ("file", "region", "seed", "changes"),
    [
        ("B_seed7.json", "B", 7, {}),
        # At ae9da7d the CLI flag was the override {"tyre_stiffness_factor": 1.25}; the setting
        # must give the very same vehicle and numbers.
        ("A_seed3_tyre125.json", "A", 3, {"tyre_stiffness_factor": 1.25}),
    ],
)
def test_defaults_reproduce_the_results_of_ae9da7d_exactly(
    file: str, region: str, seed: int, changes: dict[str, Any]
) -> None:
    old = json.loads((SCHEMA2 / file).read_text())
    settings = CampaignSettings(
        simulations_per_situation=4,
        profile_length_km=1.0,
        virtual_customers=300,
        bootstrap_replicates=100,
        **changes,
    )
    result = run_campaign(reference_region(region), DEFAULT_VEHICLE, settings, seed, workers=1)
    # Through JSON as the old file went: shortest float repr reads back the same float64, so
    # == below is bit-for-bit equality.
    new = json.loads(json.dumps(result.to_dict()))
    for key in (
        "vehicle",
        "simulations",
        "draws",
        "customers",
        "customer_simulation",
        "customer_assignment",
        "customer_usage_percent",
        "quantiles",
        "design_quantile_interval",
        "convergence",
        "contributions",
        "dataset",
    ):
        assert new[key] == old[key], key
    # Every old setting keeps its value; the new ones are at their defaults.
    for name, value in old["settings"].items():
        assert new["settings"][name] == value, name
    # The old file, without "realised", reads back and gets it from its draws.
    assert "realised" not in old
    back = CampaignResult.from_dict(old)
    assert back.realised == result.realised
    assert new["realised"] == json.loads(json.dumps(result.realised))


# -- S0 distributions ---------------------------------------------------------------------------
def _law(distribution: str, mean: float, std: float) -> Any:
    """The scipy law the formulas of the task give (an independent statement of them)."""
    if distribution == "lognormal":
        var_ln = math.log(1.0 + std**2 / mean**2)
        return stats.lognorm(s=math.sqrt(var_ln), scale=math.exp(math.log(mean) - var_ln / 2))
    return stats.gamma(a=mean**2 / std**2, scale=std**2 / mean)


@pytest.mark.parametrize("distribution", ["lognormal", "gamma"])
def test_s0_law_has_the_tables_mean_and_std_exactly(distribution: str) -> None:
    for region in (A, B):
        for st in region.road_types.values():
            law = _law(distribution, st.s0_mean, st.s0_std)
            assert law.mean() == pytest.approx(st.s0_mean, rel=1e-12)
            assert law.std() == pytest.approx(st.s0_std, rel=1e-10)
            # The inversion is that law's quantile function, tails included: u from the
            # smallest to the largest value `open_uniform` returns, and across u = 1/2 where
            # the inversion switches to the upper-tail form.
            for u in (2.0**-53, 1e-9, 0.25, 0.5, math.nextafter(0.5, 1.0), 0.9, 1 - 2.0**-53):
                x = _inverse_positive(distribution, st.s0_mean, st.s0_std, u)
                assert x > 0.0 and math.isfinite(x)
                # rel 1e-9: scipy's ppf and the special functions agree to a few ulp except in
                # the far tails, where both are conditioned by the law itself.
                assert x == pytest.approx(float(law.ppf(u)), rel=1e-9), (u, st)


def _s0_sample(distribution: str, mean: float, std: float, n: int) -> np.ndarray:
    # Real S0 streams: key (0, s, 1 + j, 0, 0) for customers s = 0..n-1 of situation 0.
    return np.array(
        [
            _draw_s0(distribution, mean, std, _quantity_generator(11, s, 0, 0, "s0"), "S0")
            for s in range(n)
        ]
    )


@pytest.mark.parametrize("distribution", ["lognormal", "gamma"])
@pytest.mark.parametrize(("region", "road_type"), [("A", "country"), ("B", "highway")])
def test_s0_draws_have_the_tables_mean_and_std(
    distribution: str, region: str, road_type: str
) -> None:
    st = reference_region(region).road_types[road_type]
    n = 6000
    x = _s0_sample(distribution, st.s0_mean, st.s0_std, n)
    # Standard errors of the sample mean, std/√n, and of the sample std, std·√((κ + 2)/(4n))
    # with κ the law's excess kurtosis (delta method); 4 of them: a false failure with
    # probability ~1e-4 each, while a law with the wrong parameters (say σ_ln² = CV², which
    # misses the std by ~8 % at CV 0.8) lies far outside.
    kurt = float(_law(distribution, st.s0_mean, st.s0_std).stats(moments="k"))
    se_mean = st.s0_std / math.sqrt(n)
    se_std = st.s0_std * math.sqrt((kurt + 2.0) / (4.0 * n))
    assert abs(x.mean() - st.s0_mean) < 4 * se_mean
    assert abs(x.std(ddof=1) - st.s0_std) < 4 * se_std


def test_the_three_s0_laws_share_one_uniform_per_road() -> None:
    st = B.road_types["highway"]
    draws = {d: _s0_sample(d, st.s0_mean, st.s0_std, 400) for d in ("normal", "lognormal", "gamma")}
    # Common random numbers: the same uniform, through increasing maps, gives the same rank.
    order = np.argsort(draws["normal"])
    for d in ("lognormal", "gamma"):
        np.testing.assert_array_equal(np.argsort(draws[d]), order)
    for d in draws:
        assert _draw_s0(d, 2e-5, 0.0, np.random.default_rng(0), "S0") == 2e-5  # std 0: the mean


def test_the_s0_distribution_changes_s0_alone_in_a_campaign() -> None:
    base = simulate_customers(A, DEFAULT_VEHICLE, TINY, 5, [0, 1])
    for d in ("lognormal", "gamma"):
        other = simulate_customers(
            A, DEFAULT_VEHICLE, dataclasses.replace(TINY, s0_distribution=d), 5, [0, 1]
        )
        np.testing.assert_array_equal(other.theta, base.theta)
        np.testing.assert_array_equal(other.speed_kmh, base.speed_kmh)
        assert not np.array_equal(other.s0, base.s0)
        for j in range(15):
            st = A.road_types[SITUATIONS[j].road_type]
            for row in range(2):
                above = _inverse_positive(d, st.s0_mean, st.s0_std, 0.5) < other.s0[row, j]
                # The same uniform: above the median in one law iff above it in the other.
                assert above == (base.s0[row, j] > _median_truncated(st.s0_mean, st.s0_std))


def _median_truncated(mean: float, std: float) -> float:
    """Median of N(mean, std²) truncated at > 0."""
    a = stats.norm.cdf(-mean / std)
    return float(mean + std * stats.norm.ppf(a + 0.5 * (1 - a)))


# -- s0_scale and speed_scale -------------------------------------------------------------------
def test_s0_scale_scales_every_damage_by_its_cube_at_beta_6() -> None:
    base = simulate_customers(A, DEFAULT_VEHICLE, TINY, 9, [0, 1])
    c = 1.7
    scaled = simulate_customers(
        A, DEFAULT_VEHICLE, dataclasses.replace(TINY, s0_scale=c), 9, [0, 1]
    )
    np.testing.assert_array_equal(scaled.s0, c * base.s0)  # after the draw: same numbers
    np.testing.assert_array_equal(scaled.theta, base.theta)
    np.testing.assert_array_equal(scaled.speed_kmh, base.speed_kmh)
    # Heights ∝ √S0 and the response is linear, so at β = 6 the damage is ∝ S0³. Not exactly:
    # both profiles are stored in float32 (relative rounding 6e-8 per height, independently
    # in each), which moves a sum of range⁶ by ~1e-6 relative at most; 1e-5 has margin and is
    # still far below anything but the cube (c² or c⁴ would miss by 40 % or more).
    for criterion in CRITERIA:
        np.testing.assert_allclose(
            scaled.damage[criterion], base.damage[criterion] * c**3, rtol=1e-5
        )


def test_speed_scale_multiplies_every_drawn_speed_exactly() -> None:
    scaled = dataclasses.replace(TINY, speed_scale=0.8)
    for s in (0, 4, 17):
        base = customer_speeds(A, TINY, 3, s)
        np.testing.assert_array_equal(customer_speeds(A, scaled, 3, s), base * 0.8)
        # The edd8a49 streams rebuild old results, which had no scale.
        np.testing.assert_array_equal(
            customer_speeds(A, scaled, 3, s, streams=1), customer_speeds(A, TINY, 3, s, streams=1)
        )
    block = simulate_customers(A, DEFAULT_VEHICLE, scaled, 3, [4])
    np.testing.assert_array_equal(block.speed_kmh[0], customer_speeds(A, TINY, 3, 4) * 0.8)


# -- k roads per situation ----------------------------------------------------------------------
K_ROADS = CampaignSettings(
    simulations_per_situation=2, profile_length_km=0.6, roads_per_situation=3
)


@pytest.fixture(scope="module")
def k_block() -> SimulationBlock:
    return simulate_customers(A, DEFAULT_VEHICLE, K_ROADS, 4, [0, 1])


def test_k_roads_sum_to_the_situation_damage(k_block: SimulationBlock) -> None:
    assert k_block.s0.shape == k_block.theta.shape == (2, 15, 3)
    assert k_block.speed_kmh.shape == k_block.damage["sprung_acceleration"].shape == (2, 15)
    for s in (0, 1):
        for j in range(15):
            total = dict.fromkeys(CRITERIA, 0.0)
            for r in range(3):
                s0, theta, speed, profile = regenerate_road(A, K_ROADS, 4, s, j, road=r)
                assert (s0, theta) == (k_block.s0[s, j, r], k_block.theta[s, j, r])
                assert speed == k_block.speed_kmh[s, j]  # one mean speed per situation
                assert profile.heights.size == 4000  # L/k = 200 m at 0.05 m
                # Independently: the continuous-time simulation and the stand-alone counter.
                y = simulate(
                    DEFAULT_VEHICLE.quarter_car(SITUATIONS[j].payload),
                    profile.heights,
                    0.05,
                    speed / 3.6,
                    outputs=CRITERIA,
                )
                for i, c in enumerate(CRITERIA):
                    total[c] += pseudo_damage(y[:, i], 6.0)
            for c in CRITERIA:
                # rel 1e-12, as the one-road drill-down test: the same exact discretisation.
                assert total[c] == pytest.approx(k_block.damage[c][s, j], rel=1e-12)
    with pytest.raises(ValueError, match="road"):
        regenerate_road(A, K_ROADS, 4, 0, 0, road=3)
    with pytest.raises(ValueError, match="road"):
        regenerate_road(A, TINY, 4, 0, 0, road=1)


def test_road_0_keeps_its_draws_and_blocks_concatenate(k_block: SimulationBlock) -> None:
    one = simulate_customers(
        A, DEFAULT_VEHICLE, dataclasses.replace(K_ROADS, roads_per_situation=1), 4, [0, 1]
    )
    assert one.s0.shape == (2, 15)
    # Road 0 reads the keys (0, s, 1 + j, 0, q) of the one-road campaign: the same S0 and θ.
    np.testing.assert_array_equal(k_block.s0[:, :, 0], one.s0)
    np.testing.assert_array_equal(k_block.theta[:, :, 0], one.theta)
    assert np.all(k_block.s0[:, :, 1] != k_block.s0[:, :, 0])
    parts = [simulate_customers(A, DEFAULT_VEHICLE, K_ROADS, 4, [i]) for i in (1, 0)]
    merged = SimulationBlock.concatenate(parts)
    np.testing.assert_array_equal(merged.s0, k_block.s0)
    np.testing.assert_array_equal(merged.theta, k_block.theta)
    for c in CRITERIA:
        np.testing.assert_array_equal(merged.damage[c], k_block.damage[c])


def test_roads_shorter_than_a_section_or_a_wavelength_are_refused() -> None:
    with pytest.raises(SettingsError, match="roads_per_situation"):
        CampaignSettings(profile_length_km=0.5, roads_per_situation=3)  # 167 m < 200 m section
    with pytest.raises(SettingsError, match="roads_per_situation"):
        # 1/band_per_m[0] = 200 m, sections of 50 m: 167 m roads miss the longest wavelength.
        CampaignSettings(
            profile_length_km=0.5,
            section_length_m=50.0,
            band_per_m=(0.005, 10.0),
            roads_per_situation=3,
        )
    CampaignSettings(profile_length_km=0.6, roads_per_situation=3)  # exactly one section each
    CampaignSettings(profile_length_km=20.0, roads_per_situation=100)


def test_k_road_result_round_trips_with_its_realised_draws() -> None:
    settings = dataclasses.replace(
        K_ROADS, roads_per_situation=2, virtual_customers=40, bootstrap_replicates=20
    )
    result = run_campaign(A, DEFAULT_VEHICLE, settings, 2, workers=1)
    doc = json.loads(json.dumps(result.to_dict()))
    assert np.asarray(doc["draws"]["S0"]).shape == (2, 15, 2)
    assert np.asarray(doc["draws"]["speed_kmh"]).shape == (2, 15)
    back = CampaignResult.from_dict(doc)
    np.testing.assert_array_equal(back.simulations.s0, result.simulations.s0)
    np.testing.assert_array_equal(back.simulations.theta, result.simulations.theta)
    sim = result.simulations
    for j, situation in enumerate(SITUATIONS):
        entry = doc["realised"][situation.key]
        for name, values in (("S0", sim.s0), ("theta", sim.theta), ("speed_kmh", sim.speed_kmh)):
            flat = values[:, j].ravel()
            assert flat.size == (4 if name != "speed_kmh" else 2)  # N·k roads, N speeds
            assert entry[name] == {"mean": float(np.mean(flat)), "std": float(np.std(flat))}
    del doc["realised"]
    assert CampaignResult.from_dict(doc).realised == result.realised


# -- tyre envelope ------------------------------------------------------------------------------
def test_tyre_envelope_reaches_generate_profile(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[float] = []

    def recording(*args: Any, **kwargs: Any) -> Any:
        seen.append(kwargs["envelope_m"])
        return generate_profile(*args, **kwargs)

    monkeypatch.setattr(campaign_module, "generate_profile", recording)
    regenerate_road(A, TINY, 1, 0, 0)
    simulate_customers(A, DEFAULT_VEHICLE, dataclasses.replace(TINY, tyre_envelope_m=0.3), 1, [0])
    assert seen == [0.0] + [0.3] * 15


def test_tyre_envelope_smooths_the_same_road() -> None:
    s0, theta, speed, plain = regenerate_road(A, TINY, 1, 0, 3)
    s0_e, theta_e, speed_e, smooth = regenerate_road(
        A, dataclasses.replace(TINY, tyre_envelope_m=0.3), 1, 0, 3
    )
    assert (s0_e, theta_e, speed_e) == (s0, theta, speed)
    # An envelope attenuates the short wavelengths: less slope energy on the same road.
    assert np.std(np.diff(smooth.heights)) < np.std(np.diff(plain.heights))


# -- vehicle factors ----------------------------------------------------------------------------
def test_vehicle_factors_multiply_after_vehicle_json_and_overrides() -> None:
    v = DEFAULT_VEHICLE
    settings = CampaignSettings(
        sprung_mass_factor=1.1,
        unsprung_mass_factor=0.9,
        suspension_stiffness_factor=1.2,
        suspension_damping_factor=0.7,
        tyre_stiffness_factor=1.25,
    )
    e = effective_vehicle(v, None, settings)
    for p in ("0%", "50%", "100%"):
        assert e.sprung_mass_kg[p] == v.sprung_mass_kg[p] * 1.1
    assert e.unsprung_mass_kg == v.unsprung_mass_kg * 0.9
    assert e.suspension_stiffness_n_per_m == v.suspension_stiffness_n_per_m * 1.2
    assert e.suspension_damping_ns_per_m == v.suspension_damping_ns_per_m * 0.7
    assert e.tyre_stiffness_n_per_m == v.tyre_stiffness_n_per_m * 1.25
    # Override and setting compose: 1.25 × 1.25 = 1.5625 (200 000 → 312 500 N/m, exact here).
    both = effective_vehicle(
        v, {"tyre_stiffness_factor": 1.25}, CampaignSettings(tyre_stiffness_factor=1.25)
    )
    assert both.tyre_stiffness_n_per_m == v.tyre_stiffness_n_per_m * 1.5625
    # A value override is replaced first, then multiplied.
    set_then_scaled = effective_vehicle(
        v, {"unsprung_mass_kg": 50.0}, CampaignSettings(unsprung_mass_factor=0.9)
    )
    assert set_then_scaled.unsprung_mass_kg == 50.0 * 0.9
    assert effective_vehicle(v, {}, CampaignSettings()) == v


def test_a_campaign_applies_the_vehicle_factors_once() -> None:
    settings = dataclasses.replace(
        TINY, simulations_per_situation=2, virtual_customers=30, bootstrap_replicates=10
    )
    stiff = dataclasses.replace(settings, tyre_stiffness_factor=1.25)
    result = run_campaign(
        A, DEFAULT_VEHICLE, stiff, 1, vehicle_overrides={"tyre_stiffness_factor": 1.25}
    )
    assert result.vehicle.tyre_stiffness_n_per_m == 312_500.0
    by_hand = simulate_customers(
        A,
        DEFAULT_VEHICLE.with_overrides({"tyre_stiffness_n_per_m": 312_500.0}),
        settings,
        1,
        [0, 1],
    )
    for c in CRITERIA:
        np.testing.assert_array_equal(result.simulations.damage[c], by_hand.damage[c])
