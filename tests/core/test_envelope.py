"""Tyre-enveloping filter of the road generator (issue 13, ``docs/tyre_envelope.md``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.fft
from scipy import integrate

import roadload
from roadload import DEFAULT_VEHICLE, discretize
from roadload._fused import simulate_damage
from roadload._road import (
    _unit_amplitude,
    envelope_response,
    fft_length,
    generate_profile,
    iso8608_psd,
)

DX = 0.05
BAND = (0.01, 10.0)
# 4096 samples at 0.05 m: a length that is its own FFT length, so the returned profile is the
# whole circular signal and its rfft is the generator's spectrum.
N_SELF = 4096
LENGTH_SELF_M = N_SELF * DX


def _pair(
    envelope_m: float, *, length_m: float = LENGTH_SELF_M, seed: int = 7, **kw: object
) -> tuple[np.ndarray, np.ndarray]:
    """The same road (same seeds) with a point contact and with the envelope, as float64."""
    point = generate_profile(1e-4, 0.8, length_m, np.random.default_rng(seed), **kw)  # type: ignore[arg-type]
    env = generate_profile(
        1e-4,
        0.8,
        length_m,
        np.random.default_rng(seed),
        envelope_m=envelope_m,
        **kw,  # type: ignore[arg-type]
    )
    return np.asarray(point.heights, np.float64), np.asarray(env.heights, np.float64)


# ------------------------------------------------------------------------------------------
# The response H(n)


def test_response_is_the_transform_of_the_triangular_footprint() -> None:
    # Independent of the closed form: integrate the triangular pressure weight
    # w(x) = (2/l)(1 - 2|x|/l) on |x| <= l/2 (unit area) against cos(2πnx).
    for length in (0.1, 0.2, 0.3):
        for n in (0.0, 0.7, 2.0, 1.0 / length, 2.0 / length, 3.3 / length, 9.0):

            def weight(x: float, n: float = n, length: float = length) -> float:
                return 2.0 / length * (1.0 - 2.0 * abs(x) / length) * math.cos(2 * math.pi * n * x)

            value, _ = integrate.quad(weight, -length / 2, length / 2, points=[0.0], epsabs=1e-13)
            # quad's absolute error on a smooth integrand of magnitude <= 2/l is ~1e-14
            assert float(envelope_response(n, length)) == pytest.approx(value, abs=1e-11)


def test_response_is_nonnegative_one_at_zero_zero_at_two_over_l() -> None:
    n = np.linspace(-60.0, 60.0, 240_001)  # through many sidelobes, both signs of n
    for length in (0.05, 0.1, 0.2, 0.3, 1.0):
        h = envelope_response(n, length)
        assert h.dtype == np.float64 and h.shape == n.shape
        assert np.all(h >= 0.0) and np.all(h <= 1.0)
        np.testing.assert_array_equal(h, envelope_response(-n, length))  # even
        assert float(envelope_response(0.0, length)) == 1.0
        # sin(π) in floating point is 1.2e-16, so the zeros are ~1e-33, not exactly 0
        for k in (1, 2, 3):
            assert float(envelope_response(2.0 * k / length, length)) < 1e-30
        # monotone main lobe from 0 to the first zero
        main = envelope_response(np.linspace(0.0, 2.0 / length, 1001), length)
        assert np.all(np.diff(main) <= 0.0)
    # a plain boxcar of the same length would be negative between 1/l and 2/l; this is not
    assert float(np.sinc(1.5)) < -0.2 and float(envelope_response(1.5 / 0.2, 0.2)) > 0.04
    np.testing.assert_array_equal(envelope_response([0.0, 3.0, 9.0], 0.0), [1.0, 1.0, 1.0])


@pytest.mark.parametrize("bad", [-0.1, -1e-300, math.nan, math.inf, -math.inf, "abc", None])
def test_envelope_is_validated(bad: object) -> None:
    with pytest.raises(ValueError, match="envelope_m"):
        envelope_response([1.0], bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="envelope_m"):
        generate_profile(1e-4, 1.0, 200.0, np.random.default_rng(0), envelope_m=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="finite"):
        envelope_response([1.0, math.nan], 0.2)


def test_public_export() -> None:
    assert roadload.envelope_response is envelope_response
    assert "envelope_response" in roadload.__all__
    assert "`envelope_response`" in (roadload.__doc__ or "")


# ------------------------------------------------------------------------------------------
# In the generator


@pytest.mark.parametrize("precision", ["single", "double"])
def test_amplitude_is_the_road_amplitude_times_h(precision: str) -> None:
    single = precision == "single"
    n_fft = fft_length(400_000)
    freq = scipy.fft.rfftfreq(n_fft, d=DX)
    point64 = _unit_amplitude(n_fft, DX, BAND, 2.0, False)
    env = _unit_amplitude(n_fft, DX, BAND, 2.0, single, 0.2)
    # The product is formed in float64 and rounded once: bit for bit, no tolerance.
    expected = point64 * envelope_response(freq, 0.2)
    np.testing.assert_array_equal(env, expected.astype(np.float32) if single else expected)
    assert not env.flags.writeable


@pytest.mark.parametrize(("precision", "rtol"), [("double", 1e-13), ("single", 2e-6)])
def test_end_to_end_spectrum_ratio_is_h(precision: str, rtol: float) -> None:
    assert fft_length(N_SELF) == N_SELF
    point, env = _pair(0.2, precision=precision)
    x = scipy.fft.rfft(point)
    y = scipy.fft.rfft(env)
    h = envelope_response(scipy.fft.rfftfreq(N_SELF, d=DX), 0.2)
    # Compared in the L2 norm of the spectrum, since a bin where |X| is tiny has no meaningful
    # ratio. The residual is the FFT round trip's rounding: about eps·sqrt(log2 M) of ||X|| —
    # 1e-15 in double, 2e-7 in single (float32 eps 6e-8, 12 radix-2 stages; the float32 heights
    # are widened exactly). rtol sits ~10x above either and ~1e5 below any formula error.
    residual = np.linalg.norm(y - h * x) / np.linalg.norm(x)
    assert residual < rtol
    # the test can fail: a plain boxcar's sinc(n l) instead of H is far off
    boxcar = np.sinc(scipy.fft.rfftfreq(N_SELF, d=DX) * 0.2)
    assert np.linalg.norm(y - boxcar * x) / np.linalg.norm(x) > 1e3 * rtol
    # and bin by bin where the spectrum is well above the rounding floor
    big = np.abs(x) > 1e-3 * np.abs(x).max()
    np.testing.assert_allclose((y[big] / x[big]).real, h[big], rtol=0, atol=1e3 * rtol)
    np.testing.assert_allclose((y[big] / x[big]).imag, 0.0, atol=1e3 * rtol)


def test_shorter_profile_is_the_prefix_of_the_same_circular_signal() -> None:
    # 20 000 samples share the FFT length 20 480 with a 20 480-sample profile, hence the same
    # draws and the same filtered circular signal: the short one is its prefix.
    assert fft_length(20_000) == fft_length(20_480) == 20_480
    short = generate_profile(1e-4, 1.0, 1000.0, np.random.default_rng(3), envelope_m=0.3)
    full = generate_profile(1e-4, 1.0, 1024.0, np.random.default_rng(3), envelope_m=0.3)
    np.testing.assert_array_equal(short.heights, full.heights[:20_000])


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"precision": "double"},
        {"dtype": np.float32},
        {"normals": "numpy"},
        {"stationary": True},
        {"noise_rng": np.random.default_rng(99)},
    ],
)
def test_zero_envelope_is_bit_identical(kw: dict[str, object]) -> None:
    def make(**extra: object) -> np.ndarray:
        more = dict(kw)
        if "noise_rng" in more:
            more["noise_rng"] = np.random.default_rng(99)  # a fresh, equal stream each time
        p = generate_profile(1e-4, 0.7, 1500.0, np.random.default_rng(5), **more, **extra)  # type: ignore[arg-type]
        return np.asarray(p.heights)

    base = make()
    for zero in (0.0, 0, -0.0):
        other = make(envelope_m=zero)
        assert other.dtype == base.dtype
        np.testing.assert_array_equal(other, base)
        assert other.tobytes() == base.tobytes()
    assert not np.array_equal(make(envelope_m=0.1), base)


def test_mean_square_reduction_is_the_integral_of_gd_times_one_minus_h_squared() -> None:
    s0, length = 1e-4, 0.2
    m = 1 << 16  # its own FFT length
    assert fft_length(m) == m
    point, env = _pair(length, length_m=m * DX, seed=11, stationary=True, precision="double")
    reduction = float(np.mean(point**2) - np.mean(env**2))

    # Expectation on the generator's grid: mean(h²) = (1/M²) Σ c_k |A_k W_k|² with c_k = 2 except
    # at DC and Nyquist (1), and E|W_k|² = M for unit-variance white noise.
    freq = scipy.fft.rfftfreq(m, d=DX)
    a2 = np.asarray(_unit_amplitude(m, DX, BAND, 2.0, False), np.float64) ** 2 * s0
    c = np.full(freq.size, 2.0)
    c[0] = c[-1] = 1.0
    g = c * a2 * (1.0 - envelope_response(freq, length) ** 2) / m
    expected = float(g.sum())
    # |W_k|²/M is exponential (variance 1) in a complex bin, chi²₁ (variance 2) at the real
    # Nyquist bin; the bins are independent, so the standard deviation of the realised reduction:
    var = np.ones(freq.size)
    var[-1] = 2.0
    sigma = float(np.sqrt(np.sum(g**2 * var)))
    assert sigma < 0.05 * expected  # the test resolves the reduction to a few per cent
    assert abs(reduction - expected) < 5.0 * sigma  # 5 σ: a false alarm about once in 1.7e6

    # The grid sum is a Riemann sum (Δn = 1/(MΔx) = 3e-4 1/m) of the continuous integral
    # ∫ Gd(n)(1 - H(n)²) dn over the band; the integrand varies on the scale of 1/l = 5 1/m, so
    # the sum agrees to ~1e-4 (the half-weighted band edges dominate).
    def integrand(n: float) -> float:
        gd = float(iso8608_psd(n, s0))
        return gd * (1.0 - float(envelope_response(n, length)) ** 2)

    continuous, _ = integrate.quad(integrand, BAND[0], BAND[1], limit=200)
    assert expected == pytest.approx(continuous, rel=1e-3)
    # and the envelope removes a real share of the short-wave content (not a vacuous test)
    assert reduction > 0.0 and expected > 1e-3 * float(np.mean(point**2))


# ------------------------------------------------------------------------------------------
# Effect on the quarter car's pseudo-damage (the numbers of docs/tyre_envelope.md)

OUTPUTS = ("unsprung_acceleration", "sprung_acceleration")
# docs/tyre_envelope.md, l = 0.2 m: damage ratio (envelope / point contact), unsprung and sprung
# acceleration, β = 6, mean over seeds 0..7 of 20 km roads, S0 = 128e-6 m³, θ = 1, payload 50 %.
DOC_RATIOS_L02 = {25.0: (0.283, 0.686), 50.0: (0.525, 0.886), 85.0: (0.635, 0.953)}


def _damage_ratios(speed_kmh: float, length: float, seeds: range) -> np.ndarray:
    model = discretize(DEFAULT_VEHICLE.quarter_car("50%"), DX / (speed_kmh / 3.6), hold="foh")
    ratios = []
    for seed in seeds:
        d = [
            simulate_damage(
                model,
                generate_profile(
                    128e-6,
                    1.0,
                    20_000.0,
                    np.random.default_rng(seed),
                    envelope_m=env,
                    dtype=np.float32,
                ).heights,
                6.0,
                outputs=OUTPUTS,
            )
            for env in (0.0, length)
        ]
        ratios.append(d[1] / d[0])
    out: np.ndarray = np.mean(ratios, axis=0)
    return out


def test_damage_ratios_match_the_documented_table() -> None:
    measured = {v: _damage_ratios(v, 0.2, range(4)) for v in DOC_RATIOS_L02}
    for v, (unsprung, sprung) in DOC_RATIOS_L02.items():
        # One 20 km road's ratio scatters by ~0.01 (range 0.03 over 8 seeds); the mean of the
        # first 4 seeds is within ~0.01 of the 8-seed mean of the table, so 0.02 is ~4 σ.
        np.testing.assert_allclose(measured[v], [unsprung, sprung], atol=0.02)
        # the envelope lowers both, the unsprung mass (which sees the short waves) far more
        assert 0.0 < measured[v][0] < measured[v][1] < 1.0
    # at a higher speed the wheel-hop and body modes meet longer waves, which H passes better
    u = [measured[v][0] for v in sorted(measured)]
    s = [measured[v][1] for v in sorted(measured)]
    assert u == sorted(u) and s == sorted(s)
