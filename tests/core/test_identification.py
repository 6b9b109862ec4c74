"""Identifying the road model from a profile (METHOD.md §3): Welch PSD, S0, θ, all statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.special

from roadload._identification import (
    ProfileStatistics,
    S0Fit,
    ThetaEstimate,
    band_limit,
    estimate_theta,
    expected_log_gamma_mixture,
    fit_s0,
    identify_profile,
    theta_bias_model,
    welch_psd,
)
from roadload._road import generate_profile

DX = 0.05


# ------------------------------------------------------------------------------------------
# Welch PSD


def test_welch_psd_of_white_noise_is_flat_at_two_dx_sigma2() -> None:
    """White noise of variance σ² has the one-sided PSD 2Δxσ² (m³); 40 segments → ±3 % mean."""
    rng = np.random.default_rng(0)
    sigma = 0.003
    h = sigma * rng.standard_normal(200_000)
    freq, gd = welch_psd(h, DX, segment_length_m=200.0)
    assert freq[0] == 0.0
    assert freq[-1] == pytest.approx(0.5 / DX)
    inner = gd[1:-1]
    assert inner.mean() == pytest.approx(2 * DX * sigma**2, rel=0.01)
    # integral of the PSD is the variance
    assert np.trapezoid(gd, freq) == pytest.approx(h.var(), rel=0.01)


@pytest.mark.parametrize(
    ("heights", "step", "kwargs", "match"),
    [
        (np.zeros(1000), 0.0, {}, "spatial_step_m"),
        (np.zeros(1000), -0.1, {}, "spatial_step_m"),
        (np.array([0.0, np.nan, 1.0] * 400), DX, {"segment_length_m": 10.0}, "finite"),
        (np.zeros((10, 10)), DX, {}, "1-D"),
        (np.zeros(1000), DX, {}, "shorter than one Welch segment"),
        (np.zeros(1000), DX, {"segment_length_m": 0.0}, "segment_length_m"),
    ],
)
def test_welch_psd_validates(
    heights: np.ndarray, step: float, kwargs: dict[str, float], match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        welch_psd(heights, step, **kwargs)


# ------------------------------------------------------------------------------------------
# S0


def test_fit_s0_recovers_s0_of_stationary_profiles() -> None:
    """Stationary 20 km class-B profiles: each fit within ±5 %, the 5-seed mean within ±2 %.

    Measured spread of one 20 km fit (30 seeds, during development): 1.1 % standard deviation
    (Welch bins of ~150 degrees of freedom, ~230 equivalent bins with the 1/n weighting), so
    ±5 % is about 4.5 standard deviations and ±2 % on a 5-seed mean about 4.
    """
    fits = []
    for seed in range(5):
        p = generate_profile(64e-6, 1.0, 20_000.0, np.random.default_rng(seed), stationary=True)
        fit = fit_s0(p.heights, DX)
        assert isinstance(fit, S0Fit)
        assert fit.waviness == 2.0
        assert fit.band_per_m == (0.05, 1.0)
        assert fit.iso_class == "B"
        assert fit.s0 == pytest.approx(64e-6, rel=0.05)
        fits.append(fit.s0)
    assert np.mean(fits) == pytest.approx(64e-6, rel=0.02)


def test_fit_s0_of_gamma_modulated_profiles_reads_the_realised_level() -> None:
    """With ratios not renormalised a profile's level is S0 · mean(r_j): compare with that.

    Spread measured over 30 seeds of 20 km at θ = 1: 1.9 %; ±8 % is about 4 standard deviations.
    """
    for seed in range(5):
        p = generate_profile(1e-4, 1.0, 20_000.0, np.random.default_rng(100 + seed))
        fit = fit_s0(p.heights, DX)
        assert fit.s0 == pytest.approx(1e-4 * p.section_ratios.mean(), rel=0.08)


@pytest.mark.parametrize("waviness", [2.0, 2.5])
def test_fit_s0_can_fit_the_waviness(waviness: float) -> None:
    """Fitted w within ±0.06 (measured spread 0.013 at 20 km, stationary: 4.6 sd)."""
    p = generate_profile(
        64e-6, 1.0, 20_000.0, np.random.default_rng(7), stationary=True, waviness=waviness
    )
    fit = fit_s0(p.heights, DX, fit_waviness=True)
    assert fit.waviness == pytest.approx(waviness, abs=0.06)
    assert fit.s0 == pytest.approx(64e-6, rel=0.05)
    fixed = fit_s0(p.heights, DX, waviness=waviness)
    assert fixed.waviness == waviness
    assert fixed.s0 == pytest.approx(64e-6, rel=0.05)


def test_fit_s0_validates() -> None:
    p = generate_profile(64e-6, 1.0, 2000.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="Nyquist"):
        fit_s0(p.heights, DX, band_per_m=(0.05, 11.0))
    with pytest.raises(ValueError, match="lower < upper"):
        fit_s0(p.heights, DX, band_per_m=(1.0, 0.05))
    with pytest.raises(ValueError, match="too short"):
        fit_s0(p.heights[:4000], DX)  # 200 m cannot resolve 0.05 1/m with 5 bins and 4 segments
    with pytest.raises(ValueError, match="finite"):
        fit_s0(np.full(40_000, np.inf), DX)


# ------------------------------------------------------------------------------------------
# θ


def test_band_limit_removes_out_of_band_content_and_end_steps() -> None:
    """A 0.2 m⁻¹ wave survives; a long wave, a 5 m⁻¹ wave, an offset and a ramp are removed.

    The ramp makes the two ends differ by 4 m: without the end-to-end detrending the FFT's
    periodic extension would see a 4 m step and leak it into the band. Interior error < 1 % of the
    in-band amplitude (measured 0.1 %); the last 200 m at each end feel the slope kink.
    """
    x = np.arange(40_000) * DX
    inband = 0.01 * np.sin(2 * np.pi * 0.2 * x)
    h = inband + 0.5 * np.sin(2 * np.pi * 0.002 * x) + 0.001 * np.sin(2 * np.pi * 5.0 * x)
    h += 3.0 + 0.002 * x
    y = band_limit(h, DX, (0.05, 1.0))
    middle = slice(4000, -4000)
    assert np.max(np.abs(y[middle] - inband[middle])) < 1e-4


@pytest.mark.parametrize("theta", [0.6, 1.0, 2.0])
def test_theta_is_recovered_from_50_km_profiles(theta: float) -> None:
    """θ ∈ {0.6, 1, 2}: mean over 5 seeds within ±15 %, every seed within ±30 %.

    The estimator's bias correction is analytic (leakage across section ends and degrees of
    freedom computed from the PSD shape, `theta_bias_model`): no constant was fitted to any
    profile, so these seeds are profiles the method was not calibrated on. The irreducible
    sampling error of θ from 250 sections is ≈ 7.5–8.5 % (Fisher information of the gamma shape)
    and the correction adds a little; ±30 % per seed is about 3 standard deviations, ±15 % on
    the 5-seed mean about 3.5.
    """
    estimates = []
    for seed in range(5):
        p = generate_profile(1e-4, theta, 50_000.0, np.random.default_rng(seed))
        est = estimate_theta(p.heights, DX)
        assert est.n_sections == 250
        assert est.theta == pytest.approx(theta, rel=0.30), f"seed {seed}: {est.theta:.3f}"
        estimates.append(est.theta)
    assert np.mean(estimates) == pytest.approx(theta, rel=0.15)


def test_uncorrected_band_limited_theta_reads_high_at_small_theta() -> None:
    """The bias the correction removes: θ = 0.6 reads 0.72 uncorrected (docs/road_model.md)."""
    p = generate_profile(1e-4, 0.6, 50_000.0, np.random.default_rng(1))
    est = estimate_theta(p.heights, DX)
    raw = estimate_theta(p.heights, DX, correct_bias=False)
    assert raw.theta == est.theta_uncorrected
    assert est.theta_uncorrected > est.theta


def test_theta_estimate_contents() -> None:
    p = generate_profile(1e-4, 1.0, 10_100.0, np.random.default_rng(3))
    est = estimate_theta(p.heights, DX)
    assert isinstance(est, ThetaEstimate)
    assert est.n_sections == 50  # the last 100 m are an incomplete section
    assert est.section_ratios.shape == (50,)
    assert est.section_ratios.mean() == pytest.approx(1.0)
    assert est.section_variance_m2.shape == (50,)
    assert est.band_per_m == (0.05, 1.0)
    assert est.log_moment == pytest.approx(-np.mean(np.log(est.section_ratios)))
    # the raw estimate solves the gamma ML equation with mean 1
    t = est.theta_uncorrected
    assert math.log(t) - scipy.special.digamma(t) == pytest.approx(est.log_moment, rel=1e-8)


def test_bias_model_of_the_default_settings() -> None:
    """200 m sections at 0.05–1 m⁻¹, w = 2: ν ≈ 2L(∫G)²/∫G² = 2·200·19²/2666 ≈ 54 (white-noise
    formula, within 10 % of the exact triangle-weighted value) and leakage weights summing to 1."""
    model = theta_bias_model(DX, 4000, (0.05, 1.0), 2.0)
    assert model.dof == pytest.approx(2 * 200 * 19**2 / ((8000 - 1) / 3), rel=0.10)
    weights = model.leakage_weights
    assert weights.sum() + model.far_weight == pytest.approx(1.0)
    np.testing.assert_allclose(weights, weights[::-1], rtol=1e-9)
    assert 0.9 < weights[weights.size // 2] < 1.0


def test_theta_of_a_stationary_profile_is_large() -> None:
    """Stationary: the section ratios vary only by sampling noise, which the correction expects.

    The log-moment left after removing the noise has a standard deviation of about
    sqrt(2/ν)/sqrt(N) = 0.012, i.e. θ ≈ 1/(2 · 0.012) ≈ 40 at one standard deviation; θ > 10
    allows four.
    """
    p = generate_profile(1e-4, 1.0, 50_000.0, np.random.default_rng(8), stationary=True)
    est = estimate_theta(p.heights, DX)
    assert est.theta > 10.0


def test_estimate_theta_validates() -> None:
    p = generate_profile(1e-4, 1.0, 2000.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="at least 2"):
        estimate_theta(p.heights[:6000], DX)  # 300 m: one complete section
    with pytest.raises(ValueError, match="longest wavelength"):
        estimate_theta(p.heights, DX, section_length_m=10.0)
    with pytest.raises(ValueError, match="Nyquist"):
        estimate_theta(p.heights, DX, band_per_m=(0.05, 20.0))
    with pytest.raises(ValueError, match="section_length_m"):
        estimate_theta(p.heights, DX, section_length_m=-200.0)
    with pytest.raises(ValueError, match="finite"):
        estimate_theta(np.where(np.arange(p.heights.size) == 5, np.nan, p.heights), DX)
    with pytest.raises(ValueError, match="zero band-limited variance"):
        estimate_theta(np.zeros(40_000), DX)


# ------------------------------------------------------------------------------------------
# all statistics


def test_identify_profile() -> None:
    p = generate_profile(64e-6, 1.5, 20_000.0, np.random.default_rng(21))
    stats = identify_profile(p.heights, DX)
    assert isinstance(stats, ProfileStatistics)
    assert stats.length_m == pytest.approx(20_000.0)
    assert stats.waviness == 2.0
    assert stats.s0 == pytest.approx(64e-6 * p.section_ratios.mean(), rel=0.08)
    assert stats.iso_class == "B"
    assert 0.75 < stats.theta < 3.0  # 100 sections: sampling error ≈ 13 %
    assert stats.iri_m_per_km > 0.0
    assert stats.section_variance_m2.shape == (100,)
    assert stats.section_iri_m_per_km.shape == (100,)
    # rougher sections have a higher IRI
    assert np.corrcoef(np.sqrt(stats.section_variance_m2), stats.section_iri_m_per_km)[0, 1] > 0.8
    assert stats.section_length_m == 200.0
    assert stats.band_per_m == (0.05, 1.0)


@pytest.mark.parametrize("theta", [0.05, 0.6, 3.0])
def test_expected_log_gamma_mixture_identities(theta: float) -> None:
    """One weight: E log r = ψ(θ) − log θ. N weights 1/N: the mean of N gammas is
    Gamma(Nθ, 1/(Nθ)), E log = ψ(Nθ) − log(Nθ). Both exact, so only rounding separates them."""
    single = expected_log_gamma_mixture(theta, [1.0])
    assert single == pytest.approx(scipy.special.digamma(theta) - math.log(theta), abs=1e-10)
    mean25 = expected_log_gamma_mixture(theta, [1 / 25], [25])
    expected = scipy.special.digamma(25 * theta) - math.log(25 * theta)
    assert mean25 == pytest.approx(expected, abs=1e-10)
    # splitting a weight into equal parts is the same as counting it
    split = expected_log_gamma_mixture(theta, [0.5, 0.25, 0.25])
    counted = expected_log_gamma_mixture(theta, [0.5, 0.25], [1, 2])
    assert split == pytest.approx(counted, abs=1e-12)


def test_theta_on_very_few_sections_is_finite() -> None:
    p = generate_profile(1e-4, 1.0, 600.0, np.random.default_rng(12))
    est = estimate_theta(p.heights, DX)
    assert est.n_sections == 3
    assert 0.0 < est.theta
