"""Spectral cross-check of the pseudo-damage (roadload._spectral).

Four kinds of evidence:

* the peer: FLife's Dirlik and Tovo–Benasciutti estimators on the very PSD grid give the same
  numbers once its amplitude convention ``(1/C) Σ s^k`` is turned into ranges (``2^k``);
* exactness of the discrete-time response spectrum: ``m0`` of the sampled model's transfer
  function equals the discrete Lyapunov variance of the recursion, and the variance of simulated
  responses on generated roads within their sampling error;
* the section modulation factor ``E[r^(β/2)]`` against closed forms and a Monte-Carlo average;
* Dirlik against rainflow on stationary Gaussian roads at the defaults, all 15 situations.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings

import numpy as np
import pytest
import scipy.linalg

import roadload
from roadload._spectral import (
    SpectralMoments,
    _discrete_response,
    dirlik_damage,
    expected_profile_damage,
    gamma_modulation_factor,
    response_psd,
    spectral_moments,
    tovo_benasciutti_damage,
)

with warnings.catch_warnings():
    # FLife imports matplotlib-based helpers that may warn about a font cache or backend
    warnings.simplefilter("ignore")
    import FLife  # type: ignore[import-untyped]

CRITERIA = ("sprung_acceleration", "unsprung_acceleration", "suspension_travel")
ALL_CRITERIA = (*CRITERIA, "tyre_force", "suspension_force")
CAR = roadload.DEFAULT_VEHICLE.quarter_car("50%")


def _flife_damage_per_second(sd: object, method: str, beta: float) -> float:
    """FLife's expected damage per second, in *ranges*: ``2^k C / life(C, k)``.

    FLife writes the S-N curve as ``N S^k = C`` with S the cycle *amplitude*, so its damage rate
    is ``(1/C) E[Σ s^k] / T``; a range is twice the amplitude, hence ``Σ Δ^k = 2^k Σ s^k``. C = 1
    keeps the numbers as they are.
    """
    if method == "dirlik":
        life = FLife.Dirlik(sd).get_life(1.0, beta)
    elif method == "tb2005":
        life = FLife.TovoBenasciutti(sd).get_life(1.0, beta, method="method 2")
    else:
        life = FLife.TovoBenasciutti(sd).get_life(1.0, beta, method="method 3")
    return float(2.0**beta / life)


# ------------------------------------------------------------------------------------------------
# (a) the peer
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("criterion", ALL_CRITERIA)
@pytest.mark.parametrize("speed_kmh", [25.0, 84.0])
def test_dirlik_and_tovo_benasciutti_equal_flife(criterion: str, speed_kmh: float) -> None:
    f, g = response_psd(CAR, speed_kmh, 1e-4, (0.01, 10.0), criterion)
    moments = spectral_moments(f, g)
    sd = FLife.SpectralData(input={"PSD": g, "f": f})
    # FLife integrates (2πf)^k G(f) df by the same trapezoidal rule on the same grid
    for k, mine in ((0, moments.m0), (1, moments.m1), (2, moments.m2), (4, moments.m4)):
        assert sd.moments[k] == pytest.approx((2.0 * math.pi) ** k * mine, rel=1e-12)
    assert sd.alpha075 == pytest.approx(moments.alpha0_75, rel=1e-12)
    for beta in (3.0, 6.0, 9.0):
        # Same formulas on the same moments: only the order of a few roundings differs
        # (observed ≤ 2e-15); 1e-12 leaves room for other BLAS/libm builds, and any slip in a
        # coefficient, a 2^β or a rate would be off by far more.
        pairs = (
            (dirlik_damage(moments, beta), "dirlik"),
            (tovo_benasciutti_damage(moments, beta), "tb2005"),
            (tovo_benasciutti_damage(moments, beta, weighting="2006"), "tb2006"),
        )
        for mine, method in pairs:
            assert mine == pytest.approx(_flife_damage_per_second(sd, method, beta), rel=1e-12)


def test_damage_scales_with_duration_and_level() -> None:
    f, g = response_psd(CAR, 50.0, 1e-4, (0.01, 10.0), "sprung_acceleration")
    one = spectral_moments(f, g)
    quadrupled = spectral_moments(f, 4.0 * g)  # twice the standard deviation
    for fn in (dirlik_damage, tovo_benasciutti_damage):
        assert fn(one, 6.0, 120.0) == pytest.approx(120.0 * fn(one, 6.0), rel=1e-14)
        assert fn(quadrupled, 6.0) == pytest.approx(2.0**6 * fn(one, 6.0), rel=1e-12)


def test_narrow_band_limit_is_rayleigh() -> None:
    # A thin band around 3 Hz: α₂ → 1, and both methods must reduce to Rayleigh ranges at the
    # upcrossing rate, ν₀ T (2 sqrt(2 m0))^β Γ(1 + β/2) (the narrow-band damage).
    f = np.linspace(2.99, 3.01, 2001)
    moments = spectral_moments(f, np.full(f.size, 0.5))
    assert moments.alpha2 > 0.99999
    beta = 6.0
    rayleigh = (
        moments.upcrossing_rate_hz * (2.0 * math.sqrt(2.0 * moments.m0)) ** beta * math.gamma(4.0)
    )
    # α₂ = 1 − 5.6e-6 here; the methods' corrections are of order (1 − α₂)·β ≲ 1e-4
    assert dirlik_damage(moments, beta) == pytest.approx(rayleigh, rel=1e-3)
    assert tovo_benasciutti_damage(moments, beta) == pytest.approx(rayleigh, rel=1e-3)


# ------------------------------------------------------------------------------------------------
# (d) discrete-time exactness of the response spectrum
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("criterion", ALL_CRITERIA)
@pytest.mark.parametrize("hold", ["foh", "zoh"])
def test_transfer_function_m0_equals_lyapunov_variance(criterion: str, hold: str) -> None:
    # White road samples of unit variance through the recursion ξ[k+1] = Φξ + Γu, y = Cξ + Du:
    # ξ[k] is independent of u[k], so var y = C P Cᵀ + D², P = Φ P Φᵀ + Γ Γᵀ (exact). In the
    # frequency domain the same variance is ∫₀^{f_N} |H_d(f)|² · 2Δt df (one-sided white PSD).
    dt = 0.05 / (40.0 / 3.6)
    model = roadload.discretize(CAR, dt, hold=hold)
    c, d, _ = model.output_matrices([criterion])
    p = scipy.linalg.solve_discrete_lyapunov(model.phi, np.outer(model.gamma, model.gamma))
    exact = float(c[0] @ p @ c[0] + d[0] ** 2)
    # |H_d|² is smooth, even and 1/Δt-periodic: the trapezoidal rule on [0, f_N] is half a
    # full-period rule and converges geometrically; 4097 points reach rounding level.
    f = np.linspace(0.0, 0.5 / dt, 4097)
    gain = _discrete_response(model, [criterion], f)[:, 0]
    m0 = float(np.trapezoid(np.abs(gain) ** 2 * 2.0 * dt, f))
    assert m0 == pytest.approx(exact, rel=1e-9)
    # and the model's own frequency response agrees (the same H_d)
    own = model.frequency_response(f, outputs=[criterion])[:, 0]
    assert np.allclose(own, gain, rtol=1e-12, atol=0.0)


@pytest.mark.parametrize("criterion", ALL_CRITERIA)
def test_m0_equals_variance_of_simulated_responses(criterion: str) -> None:
    speed, s0 = 40.0, 1e-4
    f, g = response_psd(CAR, speed, s0, (0.01, 10.0), criterion)
    m0 = spectral_moments(f, g).m0
    model = roadload.discretize(CAR, 0.05 / (speed / 3.6), hold="foh")
    seeds = 4
    variances = []
    for seed in range(seeds):
        road = roadload.generate_profile(
            s0, 1.0, 20_000.0, np.random.default_rng(seed), stationary=True
        )
        y = roadload.simulate_discrete(model, road.heights, outputs=[criterion])[:, 0]
        variances.append(float(np.var(y)))
    # Sampling error of a variance estimated over a duration T of a Gaussian sequence:
    # var(s²) ≈ (1/T) ∫₀ G(f)² df (one-sided G), here over `seeds` independent roads.
    duration = 20_000.0 / (speed / 3.6)
    rel_se = math.sqrt(float(np.trapezoid(g**2, f)) / (duration * seeds)) / m0
    assert rel_se < 0.02  # the test is sharp enough to see a 10 % slip
    assert np.mean(variances) == pytest.approx(m0, rel=4.0 * rel_se)


def test_response_psd_checks_its_model_and_inputs() -> None:
    model = roadload.discretize(CAR, 0.05 / (50.0 / 3.6), hold="foh")
    f1, g1 = response_psd(model, 50.0, 1e-4, (0.01, 10.0), "sprung_acceleration")
    f2, g2 = response_psd(CAR, 50.0, 1e-4, (0.01, 10.0), "sprung_acceleration")
    assert np.array_equal(f1, f2) and np.array_equal(g1, g2)
    assert f1[0] == pytest.approx(0.01 * 50.0 / 3.6) and f1[-1] == pytest.approx(10.0 * 50 / 3.6)
    with pytest.raises(ValueError, match="sampled at"):
        response_psd(model, 60.0, 1e-4, (0.01, 10.0), "sprung_acceleration")
    with pytest.raises(ValueError, match="unknown output"):
        response_psd(CAR, 50.0, 1e-4, (0.01, 10.0), "body_roll")
    with pytest.raises(ValueError, match="Nyquist"):
        response_psd(CAR, 50.0, 1e-4, (0.01, 20.0), "sprung_acceleration")
    with pytest.raises(ValueError, match="speed_kmh"):
        response_psd(CAR, 0.0, 1e-4, (0.01, 10.0), "sprung_acceleration")
    # the road PSD scales linearly with S0 and the envelope only removes power
    _, g3 = response_psd(CAR, 50.0, 3e-4, (0.01, 10.0), "sprung_acceleration")
    assert np.allclose(g3, 3.0 * g2, rtol=1e-13)
    _, g4 = response_psd(CAR, 50.0, 1e-4, (0.01, 10.0), "sprung_acceleration", envelope_m=0.2)
    assert np.all(g4 <= g2) and g4[-1] < 0.5 * g2[-1]


def test_spectral_moments_validate() -> None:
    with pytest.raises(ValueError, match="increasing"):
        spectral_moments([1.0, 1.0, 2.0], [1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match=">= 0"):
        spectral_moments([1.0, 2.0], [1.0, -1.0])
    with pytest.raises(ValueError, match="no power"):
        spectral_moments([1.0, 2.0], [0.0, 0.0])
    # a flat PSD of 2 unit²/Hz on [1, 3] Hz: m0 = 4, m1 = 8, m2 = 52/3 (trapezoid exact for m0)
    m = spectral_moments(np.linspace(1.0, 3.0, 20001), np.full(20001, 2.0))
    assert m.m0 == pytest.approx(4.0, rel=1e-14)
    assert m.m1 == pytest.approx(8.0, rel=1e-12)
    assert m.m2 == pytest.approx(52.0 / 3.0, rel=1e-8)  # trapezoid error h²/12 · ∫ g''


# ------------------------------------------------------------------------------------------------
# (c) section modulation
# ------------------------------------------------------------------------------------------------


def test_gamma_modulation_factor_closed_forms() -> None:
    assert gamma_modulation_factor(math.inf, 6.0) == 1.0
    assert gamma_modulation_factor(1.3, 2.0) == pytest.approx(1.0, rel=1e-14)  # E[r] = 1
    assert gamma_modulation_factor(1.3, 0.0) == pytest.approx(1.0, rel=1e-14)
    # θ = 1: r is exponential, E[r³] = 3! = 6
    assert gamma_modulation_factor(1.0, 6.0) == pytest.approx(6.0, rel=1e-13)
    # θ = 2: E[r³] = (θ+2)(θ+1)θ / θ³ = 24 / 8 = 3
    assert gamma_modulation_factor(2.0, 6.0) == pytest.approx(3.0, rel=1e-13)
    # large θ: E[r³] = 1 + 3/θ + 2/θ² exactly, kept to rounding (no lgamma cancellation)
    assert gamma_modulation_factor(1e6, 6.0) == pytest.approx(1.0 + 3e-6 + 2e-12, rel=1e-14)
    # tiny θ and large β do not overflow
    assert math.isfinite(gamma_modulation_factor(0.05, 40.0))
    with pytest.raises(ValueError):
        gamma_modulation_factor(0.0, 6.0)


@pytest.mark.parametrize("theta", [0.93, 1.54, 5.0, 20.0])
@pytest.mark.parametrize("beta", [3.0, 6.0])
def test_gamma_modulation_factor_vs_monte_carlo(theta: float, beta: float) -> None:
    n = 1_000_000
    r = np.random.default_rng(20261216).gamma(theta, 1.0 / theta, n)
    mc = float(np.mean(r ** (beta / 2.0)))
    exact = gamma_modulation_factor(theta, beta)
    # The standard error from the exact second moment E[r^β] = factor(θ, 2β): 5 SE, so a
    # correct formula fails about once in 1.7 million runs (the seed is fixed anyway).
    se = math.sqrt((gamma_modulation_factor(theta, 2.0 * beta) - exact**2) / n)
    assert abs(mc - exact) < 5.0 * se


# ------------------------------------------------------------------------------------------------
# expected_profile_damage
# ------------------------------------------------------------------------------------------------


def test_expected_profile_damage_composes_its_parts() -> None:
    settings = roadload.CampaignSettings()
    vehicle = roadload.DEFAULT_VEHICLE
    s0, theta, speed = 1.1e-4, 1.28, 25.3
    f, g = response_psd(
        vehicle.quarter_car("0%"), speed, s0, settings.band_per_m, "sprung_acceleration"
    )
    moments = spectral_moments(f, g)
    duration = 20_000.0 / (speed / 3.6)  # 400 000 samples of Δx / v
    factor = gamma_modulation_factor(theta, 6.0)
    got = expected_profile_damage(vehicle, "0%", s0, theta, speed, settings, method="dirlik")
    assert got == pytest.approx(dirlik_damage(moments, 6.0, duration) * factor, rel=1e-12)
    got = expected_profile_damage(
        vehicle, "0%", s0, theta, speed, settings, method="tovo_benasciutti"
    )
    want = tovo_benasciutti_damage(moments, 6.0, duration) * factor
    assert got == pytest.approx(want, rel=1e-12)
    stationary = expected_profile_damage(vehicle, "0%", s0, math.inf, speed, settings)
    # realised ratios of ones are a stationary road; 20 km of 200 m sections is 100 ratios
    ones = expected_profile_damage(
        vehicle, "0%", s0, theta, speed, settings, section_ratios=np.ones(100)
    )
    assert ones == pytest.approx(stationary, rel=1e-14)
    doubled = expected_profile_damage(
        vehicle, "0%", s0, theta, speed, settings, section_ratios=np.full(100, 2.0)
    )
    assert doubled == pytest.approx(8.0 * stationary, rel=1e-12)  # 2^(β/2)
    with pytest.raises(ValueError, match="100 section ratios"):
        expected_profile_damage(vehicle, "0%", s0, theta, speed, settings, section_ratios=[1.0])
    with pytest.raises(ValueError, match="unknown method"):
        expected_profile_damage(vehicle, "0%", s0, theta, speed, settings, method="rayleigh")  # type: ignore[arg-type]


def test_expected_profile_damage_follows_the_settings() -> None:
    base = roadload.CampaignSettings()
    vehicle = roadload.DEFAULT_VEHICLE
    args = (vehicle, "100%", 8e-5, math.inf, 36.0)
    one = expected_profile_damage(*args, base)
    # two roads per situation: each is half as long, hence half the damage
    halved = dataclasses.replace(base, roads_per_situation=2)
    assert expected_profile_damage(*args, halved) == pytest.approx(0.5 * one, rel=1e-12)
    # ×4 S0 doubles every range of a linear response: ×2^β in Σ Δ^β
    rough = expected_profile_damage(vehicle, "100%", 3.2e-4, math.inf, 36.0, base)
    assert rough == pytest.approx(2.0**6 * one, rel=1e-12)


# ------------------------------------------------------------------------------------------------
# (b) Dirlik against rainflow on stationary Gaussian roads at the defaults
# ------------------------------------------------------------------------------------------------

RAINFLOW_SEEDS = 3


@functools.cache
def _stationary_ratios() -> dict[tuple[str, str], tuple[float, float]]:
    """(situation key, criterion) -> (Dirlik / rainflow, relative SE of the rainflow mean).

    Region A's mean S0 and mean speed per road type, the default vehicle and settings (β = 6,
    20 km, Δx = 0.05 m, band 0.01–10 1/m), stationary roads, `RAINFLOW_SEEDS` roads each.
    """
    dataset = roadload.reference_region("A")
    settings = roadload.CampaignSettings()
    out: dict[tuple[str, str], tuple[float, float]] = {}
    for situation in roadload.SITUATIONS:
        stats = dataset.road_types[situation.road_type]
        s0, speed = stats.s0_mean, stats.speed_mean_kmh
        car = roadload.DEFAULT_VEHICLE.quarter_car(situation.payload)
        model = roadload.discretize(car, settings.spatial_step_m / (speed / 3.6), hold="foh")
        damage = np.empty((RAINFLOW_SEEDS, len(CRITERIA)))
        for seed in range(RAINFLOW_SEEDS):
            road = roadload.generate_profile(
                s0,
                1.0,
                settings.profile_length_m,
                np.random.default_rng(1000 + seed),
                stationary=True,
                dtype=np.float32,
            )
            y = roadload.simulate_discrete(model, road.heights, outputs=CRITERIA)
            beta = settings.basquin_beta
            damage[seed] = [roadload.pseudo_damage(y[:, c], beta) for c in range(len(CRITERIA))]
        for c, criterion in enumerate(CRITERIA):
            spectral = expected_profile_damage(
                roadload.DEFAULT_VEHICLE,
                situation.payload,
                s0,
                math.inf,
                speed,
                settings,
                criterion,
            )
            mean = float(damage[:, c].mean())
            se = float(damage[:, c].std(ddof=1)) / math.sqrt(RAINFLOW_SEEDS) / mean
            out[situation.key, criterion] = (spectral / mean, se)
    return out


@pytest.mark.slow
def test_dirlik_within_15_percent_of_rainflow_for_sprung_acceleration() -> None:
    ratios = _stationary_ratios()
    bad = {
        key: round(ratio, 3)
        for (key, criterion), (ratio, _) in ratios.items()
        if criterion == "sprung_acceleration" and abs(ratio - 1.0) > 0.15
    }
    assert not bad, bad


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="Dirlik over-predicts the rainflow damage of the wheel acceleration by 23-26 % in city "
    "and off-road: at 23-25 km/h its spectrum reaches the Nyquist frequency and the samples miss "
    "the peaks between them (docs/spectral.md §4); strict: a pass means something changed",
)
def test_dirlik_within_15_percent_of_rainflow_for_unsprung_acceleration() -> None:
    ratios = _stationary_ratios()
    bad = {
        key: round(ratio, 3)
        for (key, criterion), (ratio, _) in ratios.items()
        if criterion == "unsprung_acceleration" and abs(ratio - 1.0) > 0.15
    }
    assert not bad, bad


@pytest.mark.slow
def test_rainflow_means_are_precise_enough_to_judge_15_percent() -> None:
    # The comparison above is only meaningful if the rainflow mean of three 20 km roads is known
    # far better than 15 %: its standard error must stay below 5 % for the accelerations.
    ratios = _stationary_ratios()
    for (key, criterion), (_, se) in ratios.items():
        if criterion != "suspension_travel":
            assert se < 0.05, (key, criterion, se)


def test_spectral_moments_type() -> None:
    m = SpectralMoments(m0=1.0, m0_75=1.0, m1=1.0, m1_5=1.0, m2=4.0, m4=64.0)
    assert m.upcrossing_rate_hz == 2.0 and m.peak_rate_hz == 4.0 and m.alpha2 == 0.5
