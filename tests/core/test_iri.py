"""International Roughness Index: Golden Car at 80 km/h (ASTM E1926 procedure)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate

from roadload._iri import IRI_SPEED_M_PER_S, IriResult, iri
from roadload._road import ISO_CLASS_GEOMETRIC_MEAN, generate_profile, iso8608_psd

DX = 0.05
V = 80.0 / 3.6


def golden_car_relative_velocity_response(n: np.ndarray) -> np.ndarray:
    """Continuous Golden Car: (żs − żu)/v per metre of road height at spatial frequency n.

    Written from the equations of motion per unit sprung mass, independently of the package's
    state-space discretisation:
    ``z̈s + c(żs − żu) + k2(zs − zu) = 0``,
    ``μ z̈u − c(żs − żu) − k2(zs − zu) + k1(zu − y) = 0``,
    with k1 = 653, k2 = 63.3, μ = 0.15, c = 6 and s = i 2π n v.
    """
    k1, k2, mu, c = 653.0, 63.3, 0.15, 6.0
    s = 2j * np.pi * n * V
    body_over_wheel = (c * s + k2) / (s**2 + c * s + k2)
    wheel = k1 / (mu * s**2 + c * s + k2 + k1 - (c * s + k2) * body_over_wheel)
    out: np.ndarray = s * (body_over_wheel - 1.0) * wheel / V
    return out


def expected_iri_m_per_km(s0: float, band: tuple[float, float]) -> float:
    """IRI of a stationary Gaussian ISO 8608 road from its spectrum.

    The rectified slope |żs − żu|/v of a Gaussian road is Gaussian-based: E|X| = σ sqrt(2/π) with
    σ² = ∫ |H_rel(n)|² sinc²(π n 0.25) Gd(n) dn over the band, sinc² being the 250 mm moving
    average. Integrated over log n (the integrand spans four decades).
    """

    def integrand(u: float) -> float:
        n = np.exp(u)
        h = golden_car_relative_velocity_response(np.array([n]))[0]
        smoothing = np.sinc(n * 0.25) ** 2  # numpy's sinc(x) = sin(πx)/(πx)
        return float(abs(h) ** 2 * smoothing * iso8608_psd(n, s0)) * n

    var, _ = scipy.integrate.quad(integrand, np.log(band[0]), np.log(band[1]), limit=500)
    return 1000.0 * np.sqrt(var) * np.sqrt(2.0 / np.pi)


@pytest.mark.parametrize(("iso_class", "seed"), [("A", 1), ("B", 2), ("C", 3)])
def test_iri_of_iso_roads_matches_frequency_domain_golden_car(iso_class: str, seed: int) -> None:
    """IRI of stationary class A, B, C roads within ±5 % of the frequency-domain prediction.

    The prediction (`expected_iri_m_per_km`) uses only the continuous Golden Car transfer
    function, the ISO spectrum and the Gaussian identity E|X| = σ sqrt(2/π). The time-domain
    result differs from it by the sampling of the profile and the discrete 5-sample moving
    average (measured 0.4 %) and by the sampling error of a 10 km road (|X| decorrelates within
    tens of metres; measured spread 0.4 % at 20 km, so ≈ 0.6 % here): ±5 % is several times both.
    """
    s0 = ISO_CLASS_GEOMETRIC_MEAN[iso_class]
    band = (0.01, 10.0)
    p = generate_profile(s0, 1.0, 10_000.0, np.random.default_rng(seed), stationary=True)
    result = iri(p.heights, DX)
    assert result.overall_m_per_km == pytest.approx(expected_iri_m_per_km(s0, band), rel=0.05)


@pytest.mark.parametrize("wavelength_m", [2.0, 10.0, 40.0])
def test_sinusoid_steady_state_matches_transfer_function(wavelength_m: float) -> None:
    """A sinusoid of amplitude A: IRI = 1000 · (2/π) · A · |H_rel(n)| · |sinc(π n 0.25)|.

    The slope (h[i+5] − h[i]) / 0.25 m is exactly the slope of the 250 mm moving average at the
    samples, and holding it over a 0.05 m step changes the amplitude by sinc(π n Δx) (1e-3 at
    2 m); the sample mean of |sin| over 40+ samples per period is 2/π within 5e-4. The last
    200 m segment is far past the transient (body mode damping ratio 0.38). Tolerance 0.5 %.
    """
    amplitude = 0.005
    x = np.arange(round(1000.0 / DX)) * DX
    h = amplitude * np.sin(2 * np.pi * x / wavelength_m)
    result = iri(h, DX, segment_length_m=200.0)
    n = 1.0 / wavelength_m
    gain = abs(golden_car_relative_velocity_response(np.array([n]))[0]) * abs(np.sinc(n * 0.25))
    expected = 1000.0 * (2.0 / np.pi) * amplitude * gain
    assert result.segment_m_per_km[-2] == pytest.approx(expected, rel=0.005)


def test_flat_and_sloped_roads_have_zero_iri() -> None:
    """The 11 m initialisation puts the car in steady state on a constant grade: no transient."""
    x = np.arange(4000) * DX
    assert iri(np.zeros(4000), DX).overall_m_per_km == 0.0
    assert iri(2.0 + 0.03 * x, DX).overall_m_per_km < 1e-9


def test_iri_is_linear_and_offset_free() -> None:
    p = generate_profile(64e-6, 1.0, 2000.0, np.random.default_rng(4))
    base = iri(p.heights, DX).overall_m_per_km
    assert iri(3.0 * p.heights, DX).overall_m_per_km == pytest.approx(3.0 * base, rel=1e-12)
    assert iri(p.heights + 100.0, DX).overall_m_per_km == pytest.approx(base, rel=1e-9)


def test_segments_average_to_the_overall_iri() -> None:
    p = generate_profile(64e-6, 0.5, 2000.0, np.random.default_rng(6))
    result = iri(p.heights, DX, segment_length_m=200.0)
    assert isinstance(result, IriResult)
    assert result.segment_length_m == 200.0
    assert result.segment_m_per_km.shape == (10,)
    # the smoothing takes k = 5 steps from the end, so the last segment has 3995 steps
    sizes = np.full(10, 4000)
    sizes[-1] -= 5
    weighted = float(np.sum(result.segment_m_per_km * sizes) / sizes.sum())
    assert weighted == pytest.approx(result.overall_m_per_km, rel=1e-12)
    # roughness varies between sections of a gamma-modulated road
    assert result.segment_m_per_km.std() > 0.1 * result.segment_m_per_km.mean()
    assert iri(p.heights, DX).segment_m_per_km.size == 0
    assert iri(p.heights, DX).segment_length_m is None


def test_iri_speed_is_80_kmh() -> None:
    assert pytest.approx(80.0 / 3.6) == IRI_SPEED_M_PER_S


@pytest.mark.parametrize(
    ("heights", "step", "segment", "match"),
    [
        (np.zeros(100), DX, None, "too short"),
        (np.zeros(1000), 0.0, None, "spatial_step_m"),
        (np.zeros(1000), np.nan, None, "spatial_step_m"),
        (np.r_[np.zeros(500), np.nan, np.zeros(500)], DX, None, "finite"),
        (np.zeros((500, 2)), DX, None, "1-D"),
        (np.zeros(1000), DX, 100.0, "segment_length_m"),
        (np.zeros(1000), DX, 0.2, "smoothing base"),
        (np.zeros(1000), DX, -1.0, "segment_length_m"),
    ],
)
def test_iri_validates(heights: np.ndarray, step: float, segment: float | None, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        iri(heights, step, segment_length_m=segment)
