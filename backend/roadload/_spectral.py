"""Spectral cross-check of the rainflow pseudo-damage: response PSD, Dirlik, Benasciutti–Tovo.

A simulated profile is a Gaussian road of known spectrum driven at a constant speed through a
linear, sampled quarter car. Its response is therefore a Gaussian sequence of known spectrum, and
the expected rainflow pseudo-damage ``E[Σ nᵢ Δᵢ^β]`` follows, to the accuracy of the spectral
method, from a handful of spectral moments (``docs/spectral.md``):

1. the road's ISO 8608 displacement PSD ``Gd(n)`` (cycles/m), in time frequency ``f = n v``:
   ``G_u(f) = Gd(f / v) / v`` on ``[n_lo v, n_hi v]``;
2. the response PSD ``G_y(f) = |H_d(e^{j2πf Δt})|² G_u(f)``, ``H_d = C (zI − Φ)⁻¹ Γ + D`` of the
   *sampled* model of `roadload.discretize` (first-order hold), the very recursion the campaign
   runs, so that ``m0`` is the variance of the simulated sequence, not of the continuous model;
3. the one-sided moments ``m_k = ∫ f^k G_y(f) df`` (Hz^k) up to the band edge (the Nyquist
   frequency at the default band);
4. the expected damage by Dirlik's range density or by Benasciutti–Tovo's weighting of the
   narrow-band and range-counting bounds, per unit time, times the profile's duration ``L / v``;
5. for a gamma-modulated road (section variances ``S0 · r``, ``r ~ Gamma(θ, 1/θ)``) the factor
   ``E[r^(β/2)] = Γ(θ + β/2) / (Γ(θ) θ^(β/2))``.

Every damage here is in *ranges*, like `roadload.pseudo_damage`: ``Δ = 2 × amplitude``, so a
method written for amplitudes (FLife's ``(1/C) Σ s^k``) is ``2^β`` times smaller.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np
import numpy.typing as npt
import scipy.special

from roadload._quarter_car import (
    DiscreteModel,
    QuarterCar,
    Vehicle,
    _output_rows,
    discretize,
)
from roadload._road import (
    N0_PER_M,
    check_band,
    envelope_response,
    iso8608_psd,
    section_bounds,
)
from roadload._settings import CampaignSettings

__all__ = [
    "SPECTRAL_METHODS",
    "SpectralMoments",
    "dirlik_damage",
    "expected_profile_damage",
    "gamma_modulation_factor",
    "response_psd",
    "spectral_moments",
    "tovo_benasciutti_damage",
]

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]

SpectralMethod = Literal["dirlik", "tovo_benasciutti"]
SPECTRAL_METHODS: Final[tuple[str, ...]] = ("dirlik", "tovo_benasciutti")
"""Methods `expected_profile_damage` knows."""

TovoWeighting = Literal["2005", "2006"]

DEFAULT_FREQUENCY_POINTS: Final[int] = 4096
"""Points of the log-spaced frequency grid of `response_psd`.

The band spans three decades; 4096 points put 1.0017 between neighbours, so the trapezoidal
moments of a response whose narrowest resonance is a few tenths of a hertz wide (ζ ≈ 0.25 at
1 Hz) carry a relative quadrature error far below 1e-5 (the tests check m0 against the exact
discrete Lyapunov variance).
"""


def _positive(name: str, value: float) -> float:
    number = float(value)
    if not math.isfinite(number) or number <= 0.0:
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")
    return number


# ------------------------------------------------------------------------------------------------
# Response spectrum
# ------------------------------------------------------------------------------------------------


def _discrete_response(
    model: DiscreteModel, criteria: Sequence[str], f_hz: FloatArray
) -> ComplexArray:
    """Return ``H_d = c (zI − Φ)⁻¹ Γ + d`` of some outputs at ``z = exp(j 2π f Δt)``, (n, m).

    ``c`` and ``d`` are the output rows the kernels use (`DiscreteModel.output_matrices`: the
    rows of C, then those of the load outputs), and Φ, Γ the recursion's ``ξ[k+1] = Φ ξ[k] +
    Γ u[k]``, ``y[k] = c ξ[k] + d u[k]`` that `roadload.simulate_discrete` runs. For the
    first-order hold, Γ and d already hold the terms of ``u[k+1]`` (``Γ = Γ₁ + (Φ − I) Γ₂``,
    ``d = d_c + c Γ₂``), so H_d is the exact gain of the sampled model between the road samples
    and the output samples.
    """
    c, d, _ = model.output_matrices(criteria)
    z = np.exp(2j * np.pi * f_hz * model.dt)
    n_states = model.phi.shape[0]
    resolvent = z[:, None, None] * np.eye(n_states) - model.phi
    rhs = np.broadcast_to(model.gamma.astype(np.complex128)[:, None], (f_hz.size, n_states, 1))
    x = np.linalg.solve(resolvent, rhs)[:, :, 0]  # (n, states)
    out: ComplexArray = np.asarray(x @ c.T + d, dtype=np.complex128)
    return out


def response_psd(
    model_or_car: DiscreteModel | QuarterCar,
    speed_kmh: float,
    s0: float,
    band_per_m: tuple[float, float],
    criterion: str,
    *,
    spatial_step_m: float = 0.05,
    waviness: float = 2.0,
    envelope_m: float = 0.0,
    n_points: int = DEFAULT_FREQUENCY_POINTS,
) -> tuple[FloatArray, FloatArray]:
    """Return the one-sided PSD of a criterion on a stationary ISO 8608 road at constant speed.

    Parameters
    ----------
    model_or_car : DiscreteModel or QuarterCar
        A quarter car (sampled here with ``discretize(car, Δx / v, hold="foh")``, as the campaign
        does), or an already sampled model whose ``dt`` must equal ``Δx / v``.
    speed_kmh : float
        Constant speed v, km/h (> 0).
    s0 : float
        Roughness coefficient ``Gd(n0)``, m³ (> 0), n0 = 0.1 cycles/m.
    band_per_m : tuple of float
        (lower, upper) spatial-frequency band of the road, cycles/m; the upper edge may not exceed
        the Nyquist frequency ``1 / (2Δx)``.
    criterion : str
        An output of the quarter car, e.g. ``"sprung_acceleration"``: one of `roadload.OUTPUTS`
        or of the load outputs ``"tyre_force"``, ``"suspension_force"`` (N).
    spatial_step_m : float
        Road sampling step Δx, m.
    waviness : float
        ISO 8608 exponent w.
    envelope_m : float
        Tyre contact length of the enveloping filter, m (0: point contact); the road PSD is
        multiplied by ``envelope_response(n, l)²``, as `roadload.generate_profile` shapes it.
    n_points : int
        Points of the log-spaced frequency grid, band edges included (>= 16).

    Returns
    -------
    f_hz : numpy.ndarray, shape (n_points,)
        Time frequencies from ``n_lo · v`` to ``n_hi · v``, Hz, log-spaced.
    psd : numpy.ndarray, shape (n_points,)
        ``G_y(f) = |H_d(f)|² · Gd(f / v) / v``, one-sided, (criterion unit)²/Hz, e.g.
        (m/s²)²/Hz for an acceleration. Zero outside the grid (the road has no power there).

    Raises
    ------
    ValueError
        On a non-positive speed, S0 or step, a band outside (0, Nyquist], an unknown criterion, a
        model sampled at another interval, or too few points.

    Notes
    -----
    ``H_d = C (zI − Φ)⁻¹ Γ + D`` at ``z = exp(j 2π f Δt)`` with the matrices of the FOH recursion
    (see `roadload.discretize`; C and D are the rows of `DiscreteModel.output_matrices`): exact
    for the sampled sequences, whose aliasing and hold are part of the campaign's numbers. The
    conversion ``G(f) = Gd(n) / v`` keeps the variance: ``G(f) df = Gd(n) dn``.
    """
    speed_m_s = _positive("speed_kmh", speed_kmh) / 3.6
    s0 = _positive("s0", s0)
    step = _positive("spatial_step_m", spatial_step_m)
    lo, hi = check_band(band_per_m, step)
    if int(n_points) < 16:
        raise ValueError(f"n_points must be at least 16, got {n_points!r}")
    _output_rows(criterion)  # an unknown name fails here, before any work
    dt = step / speed_m_s
    if isinstance(model_or_car, QuarterCar):
        model = discretize(model_or_car, dt, hold="foh")
    elif isinstance(model_or_car, DiscreteModel):
        model = model_or_car
        if not math.isclose(model.dt, dt, rel_tol=1e-9):
            raise ValueError(
                f"the model is sampled at dt={model.dt:g} s but spatial_step_m / speed gives "
                f"{dt:g} s"
            )
    else:
        raise TypeError(
            f"model_or_car must be a QuarterCar or a DiscreteModel, got {type(model_or_car)!r}"
        )
    f_hz = np.geomspace(lo * speed_m_s, hi * speed_m_s, int(n_points))
    n_per_m = f_hz / speed_m_s
    road = iso8608_psd(n_per_m, s0, n0=N0_PER_M, waviness=waviness) / speed_m_s
    if envelope_m > 0.0:
        road = road * envelope_response(n_per_m, envelope_m) ** 2
    gain = _discrete_response(model, [criterion], f_hz)[:, 0]
    psd: FloatArray = np.asarray((gain.real**2 + gain.imag**2) * road, dtype=np.float64)
    return f_hz, psd


# ------------------------------------------------------------------------------------------------
# Moments
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SpectralMoments:
    """One-sided spectral moments ``m_k = ∫ f^k G(f) df`` of a response, f in Hz.

    Attributes
    ----------
    m0 : float
        Variance, unit².
    m0_75, m1, m1_5, m2, m4 : float
        Moments of order 0.75, 1, 1.5, 2 and 4, unit²·Hz^k.

    Notes
    -----
    The moments are in hertz, not rad/s: ``m_k(ω) = (2π)^k m_k(f)``. Every bandwidth parameter
    and every damage below is a ratio in which that factor cancels, except the rates, which are
    then in cycles per second.
    """

    m0: float
    m0_75: float
    m1: float
    m1_5: float
    m2: float
    m4: float

    @property
    def upcrossing_rate_hz(self) -> float:
        """Mean upcrossings of the mean level per second, ``ν₀ = sqrt(m2 / m0)``, Hz."""
        return math.sqrt(self.m2 / self.m0)

    @property
    def peak_rate_hz(self) -> float:
        """Mean peaks (local maxima) per second, ``ν_p = sqrt(m4 / m2)``, Hz."""
        return math.sqrt(self.m4 / self.m2)

    @property
    def alpha1(self) -> float:
        """Bandwidth parameter ``α₁ = m1 / sqrt(m0 m2)``."""
        return self.m1 / math.sqrt(self.m0 * self.m2)

    @property
    def alpha2(self) -> float:
        """Irregularity factor ``α₂ = m2 / sqrt(m0 m4) = ν₀ / ν_p``."""
        return self.m2 / math.sqrt(self.m0 * self.m4)

    @property
    def alpha0_75(self) -> float:
        """Bandwidth parameter ``α₀.₇₅ = m0.75 / sqrt(m0 m1.5)``."""
        return self.m0_75 / math.sqrt(self.m0 * self.m1_5)


def spectral_moments(f_hz: npt.ArrayLike, psd: npt.ArrayLike) -> SpectralMoments:
    """Return the spectral moments of a one-sided PSD by the trapezoidal rule on its grid.

    Parameters
    ----------
    f_hz : array_like, shape (n,)
        Strictly increasing, non-negative frequencies, Hz (any spacing; n >= 2).
    psd : array_like, shape (n,)
        One-sided PSD at those frequencies, unit²/Hz, >= 0; zero is assumed outside the grid.

    Returns
    -------
    SpectralMoments
        ``m_k = ∫ f^k G(f) df`` for k = 0, 0.75, 1, 1.5, 2, 4.

    Raises
    ------
    ValueError
        On shapes that differ, fewer than two points, a grid that is not strictly increasing and
        non-negative, a negative or non-finite PSD, or a PSD with no power.

    Notes
    -----
    The trapezoidal rule on the given grid is FLife's (``SpectralData`` with a PSD input), so the
    same grid gives the same moments up to the factor ``(2π)^k`` of its angular frequencies.
    """
    f = np.asarray(f_hz, dtype=np.float64)
    g = np.asarray(psd, dtype=np.float64)
    if f.ndim != 1 or f.shape != g.shape or f.size < 2:
        raise ValueError("f_hz and psd must be 1-D arrays of the same length (at least 2)")
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(g))):
        raise ValueError("f_hz and psd must be finite")
    if f[0] < 0.0 or np.any(np.diff(f) <= 0.0):
        raise ValueError("f_hz must be non-negative and strictly increasing")
    if np.any(g < 0.0):
        raise ValueError("psd must be >= 0")

    def moment(k: float) -> float:
        return float(np.trapezoid(f**k * g, f))

    m0 = moment(0.0)
    if not m0 > 0.0:
        raise ValueError("the PSD has no power (m0 = 0)")
    return SpectralMoments(
        m0=m0, m0_75=moment(0.75), m1=moment(1.0), m1_5=moment(1.5), m2=moment(2.0), m4=moment(4.0)
    )


# ------------------------------------------------------------------------------------------------
# Damage
# ------------------------------------------------------------------------------------------------


def _check_beta_duration(beta: float, duration_s: float) -> tuple[float, float]:
    b = float(beta)
    if not math.isfinite(b) or b < 0.0:
        raise ValueError(f"beta must be finite and >= 0, got {beta!r}")
    t = float(duration_s)
    if not math.isfinite(t) or t < 0.0:
        raise ValueError(f"duration_s must be finite and >= 0, got {duration_s!r}")
    return b, t


def dirlik_damage(moments: SpectralMoments, beta: float, duration_s: float = 1.0) -> float:
    """Return Dirlik's expected rainflow pseudo-damage ``E[Σ nᵢ Δᵢ^β]`` over a duration.

    Parameters
    ----------
    moments : SpectralMoments
        Of the response, Hz moments (`spectral_moments`).
    beta : float
        Basquin exponent β >= 0.
    duration_s : float
        Duration T, s (1 gives the damage per second).

    Returns
    -------
    float
        Pseudo-damage in (unit)^β, ranges Δ (as `roadload.pseudo_damage`).

    Notes
    -----
    Dirlik (1985) fits the rainflow *range* density of a stationary Gaussian process with an
    exponential and two Rayleigh terms in ``Z = Δ / (2 sqrt(m0))``; with
    ``x_m = (m1/m0) sqrt(m2/m4)``, ``γ = α₂``::

        D1 = 2 (x_m − γ²) / (1 + γ²)
        R  = (γ − x_m − D1²) / (1 − γ − D1 + D1²)
        D2 = (1 − γ − D1 + D1²) / (1 − R)
        D3 = 1 − D1 − D2
        Q  = 1.25 (γ − D3 − D2 R) / D1

    one rainflow cycle per peak (rate ``ν_p = sqrt(m4/m2)``), and the closed-form moment

        ``E[Δ^β] = (2 sqrt(m0))^β [D1 Q^β Γ(1 + β) + 2^(β/2) Γ(1 + β/2) (D2 |R|^β + D3)]``,

    so ``d = ν_p T E[Δ^β]``. FLife's ``Dirlik.get_life(C, k)`` is the same in amplitudes: its
    damage per second ``1 / life`` equals ``d / (2^k C)`` at T = 1 s.
    """
    b, t = _check_beta_duration(beta, duration_s)
    m0, m1, m2, m4 = moments.m0, moments.m1, moments.m2, moments.m4
    xm = (m1 / m0) * math.sqrt(m2 / m4)
    gamma = m2 / math.sqrt(m0 * m4)
    d1 = 2.0 * (xm - gamma**2) / (1.0 + gamma**2)
    r = (gamma - xm - d1**2) / (1.0 - gamma - d1 + d1**2)
    d2 = (1.0 - gamma - d1 + d1**2) / (1.0 - r)
    d3 = 1.0 - d1 - d2
    q = 1.25 * (gamma - d3 - d2 * r) / d1
    moment = (2.0 * math.sqrt(m0)) ** b * (
        d1 * q**b * math.gamma(1.0 + b)
        + 2.0 ** (b / 2.0) * math.gamma(1.0 + b / 2.0) * (d2 * abs(r) ** b + d3)
    )
    return float(moments.peak_rate_hz * t * moment)


def _narrowband_damage(moments: SpectralMoments, beta: float, duration_s: float) -> float:
    """Rayleigh ranges at the upcrossing rate: ``ν₀ T (2 sqrt(2 m0))^β Γ(1 + β/2)``."""
    return float(
        moments.upcrossing_rate_hz
        * duration_s
        * (2.0 * math.sqrt(2.0 * moments.m0)) ** beta
        * math.gamma(1.0 + beta / 2.0)
    )


def tovo_benasciutti_damage(
    moments: SpectralMoments,
    beta: float,
    duration_s: float = 1.0,
    *,
    weighting: TovoWeighting = "2005",
) -> float:
    """Return the Benasciutti–Tovo expected rainflow pseudo-damage ``E[Σ nᵢ Δᵢ^β]``.

    Parameters
    ----------
    moments : SpectralMoments
        Of the response (`spectral_moments`).
    beta : float
        Basquin exponent β >= 0.
    duration_s : float
        Duration T, s.
    weighting : {"2005", "2006"}
        Formula of the weight b (see Notes); "2005" is the one usually called the TB method.

    Returns
    -------
    float
        Pseudo-damage in (unit)^β, ranges Δ (as `roadload.pseudo_damage`).

    Notes
    -----
    The rainflow damage lies between the range-counting damage ``α₂^(β−1) D_NB`` and the
    narrow-band damage ``D_NB = ν₀ T (2 sqrt(2 m0))^β Γ(1 + β/2)`` (Rayleigh ranges at the
    upcrossing rate); Benasciutti and Tovo interpolate, ``d = [b + (1 − b) α₂^(β−1)] D_NB``, with

    * "2005" (Int. J. Fatigue 27, 2005):
      ``b = (α₁ − α₂) [1.112 (1 + α₁α₂ − (α₁ + α₂)) e^(2.11 α₂) + (α₁ − α₂)] / (α₂ − 1)²``;
    * "2006" (Prob. Eng. Mech. 21, 2006): ``b = (α₀.₇₅² − α₂²) / (1 − α₂²)``.

    b is used as published, not clipped to [0, 1]. These are FLife's ``TovoBenasciutti``
    ``method 2`` and ``method 3``, there in amplitudes (a factor ``2^β``).
    """
    b_exp, t = _check_beta_duration(beta, duration_s)
    a2 = moments.alpha2
    if weighting == "2005":
        a1 = moments.alpha1
        b = (a1 - a2) * (1.112 * (1.0 + a1 * a2 - (a1 + a2)) * math.exp(2.11 * a2) + (a1 - a2))
        b /= (a2 - 1.0) ** 2
    elif weighting == "2006":
        a075 = moments.alpha0_75
        b = (a075**2 - a2**2) / (1.0 - a2**2)
    else:
        raise ValueError(f"weighting must be '2005' or '2006', got {weighting!r}")
    weight = float(b + (1.0 - b) * a2 ** (b_exp - 1.0))
    return weight * _narrowband_damage(moments, b_exp, t)


def gamma_modulation_factor(theta: float, beta: float) -> float:
    """Return ``E[r^(β/2)]`` for section variance ratios ``r ~ Gamma(θ, 1/θ)`` (mean 1).

    Parameters
    ----------
    theta : float
        Gamma shape θ > 0; ``math.inf`` is a stationary road (factor 1).
    beta : float
        Basquin exponent β >= 0.

    Returns
    -------
    float
        ``Γ(θ + β/2) / (Γ(θ) θ^(β/2))``, >= 1 (Jensen; = 1 at β = 2 and at β = 0); ``inf``
        beyond the float range (θ of 0.01 with β of 300, say).

    Notes
    -----
    A section of variance ``S0 r`` has a response of standard deviation scaled by ``sqrt(r)``,
    hence cycle ranges scaled by ``sqrt(r)`` and a damage by ``r^(β/2)``; averaged over the
    sections of a long road, the stationary damage of S0 is multiplied by this moment. Evaluated
    through ``scipy.special.poch`` (accurate at large θ), ``lgamma`` when that overflows.
    """
    t = float(theta)
    if math.isnan(t) or t <= 0.0:
        raise ValueError(f"theta must be > 0, got {theta!r}")
    b = float(beta)
    if not math.isfinite(b) or b < 0.0:
        raise ValueError(f"beta must be finite and >= 0, got {beta!r}")
    if math.isinf(t):
        return 1.0
    h = b / 2.0
    # poch(θ, h) = Γ(θ + h) / Γ(θ) keeps full precision at large θ, where the difference of two
    # lgamma values of ~θ log θ loses digits (1e-9 at θ = 1e6); lgamma takes over only if the
    # ratio itself overflows (tiny θ, very large β).
    try:
        value = float(scipy.special.poch(t, h)) / float(t**h)
    except OverflowError:  # θ^h beyond the float range
        value = math.nan
    if math.isfinite(value) and value > 0.0:
        return value
    log_value = math.lgamma(t + h) - math.lgamma(t) - h * math.log(t)
    # beyond the float range the moment is infinite for all practical purposes
    return math.exp(log_value) if log_value < 709.0 else math.inf


def expected_profile_damage(
    vehicle: Vehicle,
    payload: str,
    s0: float,
    theta: float,
    speed_kmh: float,
    settings: CampaignSettings,
    criterion: str = "sprung_acceleration",
    method: SpectralMethod = "dirlik",
    *,
    section_ratios: npt.ArrayLike | None = None,
    tovo_weighting: TovoWeighting = "2005",
    n_points: int = DEFAULT_FREQUENCY_POINTS,
) -> float:
    """Return the spectral expected pseudo-damage of one simulated profile of a campaign.

    Parameters
    ----------
    vehicle : Vehicle
        The campaign's *effective* vehicle (`roadload.effective_vehicle`), as handed to
        `roadload.simulate_customers`.
    payload : str
        ``"0%"``, ``"50%"`` or ``"100%"``.
    s0 : float
        The profile's drawn S0, m³.
    theta : float
        The profile's drawn θ; ``math.inf`` for a stationary road.
    speed_kmh : float
        The situation's drawn mean speed, km/h.
    settings : CampaignSettings
        β (``basquin_beta``), Δx, band, section length, tyre envelope, and the profile length
        ``profile_length_km / roads_per_situation``.
    criterion : str
        An output of the quarter car, as for `response_psd` (the forces included).
    method : {"dirlik", "tovo_benasciutti"}
        Spectral method.
    section_ratios : array_like, optional
        The profile's realised section ratios (`roadload.RoadProfile.section_ratios`); when
        given, the length-weighted mean of ``r^(β/2)`` over its sections replaces the expected
        `gamma_modulation_factor` (the damage conditioned on the road's own sections).
    tovo_weighting : {"2005", "2006"}
        See `tovo_benasciutti_damage`.
    n_points : int
        Frequency grid of `response_psd`.

    Returns
    -------
    float
        Expected ``Σ nᵢ Δᵢ^β`` of the profile, (criterion unit)^β: the stationary damage rate of
        S0 at v, times the duration ``L / v``, times the section modulation.

    Raises
    ------
    ValueError
        On an unknown payload, criterion or method, or invalid numbers.
    """
    if method not in SPECTRAL_METHODS:
        known = ", ".join(SPECTRAL_METHODS)
        raise ValueError(f"unknown method {method!r} (expected one of {known})")
    beta = settings.basquin_beta
    speed_m_s = _positive("speed_kmh", speed_kmh) / 3.6
    length_m = settings.profile_length_m / settings.roads_per_situation
    car = vehicle.quarter_car(payload)
    f_hz, psd = response_psd(
        car,
        speed_kmh,
        s0,
        settings.band_per_m,
        criterion,
        spatial_step_m=settings.spatial_step_m,
        envelope_m=settings.tyre_envelope_m,
        n_points=n_points,
    )
    moments = spectral_moments(f_hz, psd)
    # The profile has round(L / Δx) samples of Δt each: its duration as simulated.
    n_samples = round(length_m / settings.spatial_step_m)
    duration_s = n_samples * settings.spatial_step_m / speed_m_s
    if method == "dirlik":
        stationary = dirlik_damage(moments, beta, duration_s)
    else:
        stationary = tovo_benasciutti_damage(moments, beta, duration_s, weighting=tovo_weighting)
    if section_ratios is None:
        return stationary * gamma_modulation_factor(theta, beta)
    ratios = np.asarray(section_ratios, dtype=np.float64)
    bounds = section_bounds(n_samples, settings.section_length_m, settings.spatial_step_m)
    weights = np.diff(bounds).astype(np.float64)
    if ratios.ndim != 1 or ratios.size != weights.size:
        raise ValueError(
            f"section_ratios must hold the profile's {weights.size} section ratios, "
            f"got shape {ratios.shape}"
        )
    if not np.all(np.isfinite(ratios)) or np.any(ratios < 0.0):
        raise ValueError("section_ratios must be finite and >= 0")
    realised = float(np.sum(weights * ratios ** (beta / 2.0)) / np.sum(weights))
    return stationary * realised
