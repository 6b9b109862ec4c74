"""Identifying the road model (S0, waviness, θ) and roughness statistics from a profile.

METHOD.md §3: S0 from a Welch PSD by least squares in log-log coordinates; θ by gamma maximum
likelihood on the section variances of the profile band-limited to 0.05–1 m⁻¹, followed by an
analytic bias correction computed from the PSD shape (no constant fitted to simulations).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Final

import numpy as np
import numpy.typing as npt
import scipy.fft
import scipy.special

from roadload._iri import iri
from roadload._road import N0_PER_M, check_band, iso8608_class, section_bounds

__all__ = [
    "ProfileStatistics",
    "S0Fit",
    "ThetaEstimate",
    "band_limit",
    "estimate_theta",
    "expected_log_gamma_mixture",
    "fit_s0",
    "identify_profile",
    "theta_bias_model",
    "welch_psd",
]

FloatArray = npt.NDArray[np.float64]

DEFAULT_SEGMENT_LENGTH_M: Final[float] = 500.0
"""Default Welch segment length, m: bin width 0.002 m⁻¹, so 0.05 m⁻¹ is bin 25 (see `fit_s0`)."""

THETA_BRACKET: Final[tuple[float, float]] = (1e-3, 1e6)
"""Search interval of θ; an estimate above the upper end is reported as ``inf``, one below the
lower end as the lower end."""


# --------------------------------------------------------------------------------------------
# input checks


def _as_heights(heights: npt.ArrayLike, min_samples: int = 2) -> FloatArray:
    """Return ``heights`` as a contiguous 1-D float64 array or raise ValueError."""
    h = np.ascontiguousarray(heights, dtype=np.float64)
    if h.ndim != 1:
        raise ValueError(f"heights must be 1-D, got shape {h.shape}")
    if h.size < min_samples:
        raise ValueError(f"heights must hold at least {min_samples} samples, got {h.size}")
    if not np.all(np.isfinite(h)):
        raise ValueError("heights must be finite (no NaN or inf)")
    return h


def _as_step(spatial_step_m: float) -> float:
    dx = float(spatial_step_m)
    if not math.isfinite(dx) or dx <= 0.0:
        raise ValueError(f"spatial_step_m must be a finite positive number, got {spatial_step_m!r}")
    return dx


# --------------------------------------------------------------------------------------------
# PSD and S0


def _welch(h: FloatArray, dx: float, segment_length_m: float) -> tuple[FloatArray, FloatArray, int]:
    """Welch PSD plus the number of segments averaged."""
    seg = float(segment_length_m)
    if not math.isfinite(seg) or seg <= 0.0:
        raise ValueError(f"segment_length_m must be a finite positive number, got {seg!r}")
    nperseg = round(seg / dx)
    if nperseg < 8:
        raise ValueError(f"segment_length_m={seg} holds fewer than 8 samples of {dx} m")
    if nperseg > h.size:
        raise ValueError(
            f"profile ({h.size * dx:g} m) is shorter than one Welch segment ({seg:g} m); "
            "pass a shorter segment_length_m"
        )
    noverlap = nperseg // 2
    from scipy.signal import welch  # lazily: 0.4 s of import that campaigns never need

    freq, psd = welch(
        h,
        fs=1.0 / dx,
        window="hann",
        nperseg=nperseg,
        noverlap=noverlap,
        detrend="constant",
        return_onesided=True,
        scaling="density",
    )
    n_segments = (h.size - noverlap) // (nperseg - noverlap)
    return freq.astype(np.float64), psd.astype(np.float64), int(n_segments)


def welch_psd(
    heights: npt.ArrayLike,
    spatial_step_m: float,
    *,
    segment_length_m: float = DEFAULT_SEGMENT_LENGTH_M,
) -> tuple[FloatArray, FloatArray]:
    """Estimate the one-sided displacement PSD of a profile by Welch's method.

    Parameters
    ----------
    heights : array_like of float, shape (n,)
        Elevation, m.
    spatial_step_m : float
        Sampling step Δx, m.
    segment_length_m : float
        Length of each Hann-windowed segment, m (50 % overlap). The frequency resolution is
        ``1 / segment_length_m``; the default 500 m resolves 0.05 m⁻¹ with 25 bins below it.

    Returns
    -------
    n : numpy.ndarray of float64, shape (m,)
        Spatial frequencies from 0 to the Nyquist frequency, cycles/m.
    gd : numpy.ndarray of float64, shape (m,)
        One-sided PSD, m³ (so that ``∫ gd dn`` is the variance, m²).

    Raises
    ------
    ValueError
        On non-finite heights, a non-positive step or segment length, or a profile shorter than
        one segment.
    """
    dx = _as_step(spatial_step_m)
    h = _as_heights(heights)
    freq, psd, _ = _welch(h, dx, segment_length_m)
    return freq, psd


def _welch_dof(n_segments: int, nperseg: int) -> float:
    """Equivalent degrees of freedom of a Hann, 50 %-overlap Welch estimate.

    ``ν = 2K / (1 + 2 Σ_j (1 − j/K) ρ_j)`` with ``ρ_j`` the squared normalised overlap of the
    window with itself shifted by j hops (Welch 1967; Percival & Walden §6.17). For Hann at 50 %
    ``ρ_1 ≈ 1/36`` and ``ρ_j≥2 = 0``.
    """
    from scipy.signal import get_window

    window = get_window("hann", nperseg)
    hop = nperseg - nperseg // 2
    energy = float(np.dot(window, window))
    total = 0.0
    for j in range(1, n_segments):
        shift = j * hop
        if shift >= nperseg:
            break
        rho = (float(np.dot(window[shift:], window[:-shift])) / energy) ** 2
        total += (1.0 - j / n_segments) * rho
    return 2.0 * n_segments / (1.0 + 2.0 * total)


@dataclass(frozen=True)
class S0Fit:
    """ISO 8608 fit of a profile's PSD.

    Attributes
    ----------
    s0 : float
        Roughness coefficient ``Gd(n0)``, m³.
    waviness : float
        Exponent w (2 unless fitted).
    band_per_m : tuple of float
        Band of the fit, cycles/m.
    iso_class : str
        ISO 8608 class of ``s0``.
    """

    s0: float
    waviness: float
    band_per_m: tuple[float, float]
    iso_class: str


def _s0_segment_length(lo: float, length_m: float) -> float:
    """Welch segment for the S0 fit: 25 bins below the band's lower edge, ≥ 4 segments.

    The Hann kernel smooths the PSD over about ±1 bin; on ``n^(-2)`` that biases bin k by about
    ``+1/k²`` (second moment of the Hann spectral window, 1/3 bin², times Gd''/2Gd = 3/n²), so
    bin 25 is biased by 0.16 %. Shorter profiles fall back to shorter segments down to 5 bins
    (4 % at the band's lower edge only).
    """
    preferred = 25.0 / lo
    seg = min(preferred, length_m / 4.0)
    if seg < 5.0 / lo:
        raise ValueError(
            f"profile of {length_m:g} m is too short to fit the band from {lo:g} 1/m: "
            f"it needs at least {20.0 / lo:g} m"
        )
    return seg


def fit_s0(
    heights: npt.ArrayLike,
    spatial_step_m: float,
    *,
    band_per_m: tuple[float, float] = (0.05, 1.0),
    fit_waviness: bool = False,
    waviness: float = 2.0,
    segment_length_m: float | None = None,
) -> S0Fit:
    """Fit ``Gd(n) = S0 · (n/n0)^(-w)`` to the Welch PSD of a profile.

    Parameters
    ----------
    heights : array_like of float, shape (n,)
        Elevation, m.
    spatial_step_m : float
        Sampling step Δx, m.
    band_per_m : tuple of float
        Band of the fit, cycles/m (0.05–1 m⁻¹: where estimates from vehicle responses are trusted).
    fit_waviness : bool
        If True fit w as well; otherwise w is fixed at ``waviness``.
    waviness : float
        The fixed w when ``fit_waviness`` is False.
    segment_length_m : float, optional
        Welch segment length, m; by default ``25 / band_per_m[0]`` (see Notes).

    Returns
    -------
    S0Fit

    Raises
    ------
    ValueError
        On invalid heights or step, a band outside (0, Nyquist], or a profile too short for it.

    Notes
    -----
    Weighted least squares of ``log Gd_k = log S0 − w log(n_k/n0)`` over the Welch bins inside the
    band, each bin weighted by ``1/n_k``: every bin then stands for the same width in ``log n``, so
    each decade counts equally instead of the many high-frequency bins dominating (with uniform
    weights, 95 % of the weight of 0.05–1 m⁻¹ lies above 0.1 m⁻¹ and S0, defined at 0.1 m⁻¹, would
    be an extrapolation from about 0.5 m⁻¹). With w fixed this is
    ``log S0 = Σ_k (log Gd_k + w log(n_k/n0)) / n_k / Σ_k 1/n_k``. It costs little precision when
    the spectrum is a power law: the equivalent number of bins drops from N to ``(Σ 1/n)² / Σ 1/n²``
    (475 → 230 for 0.05–1 m⁻¹ with 500 m segments).

    A Welch bin with ν equivalent degrees of freedom is distributed as ``Gd χ²_ν / ν``, whose log
    is biased by ``ψ(ν/2) − log(ν/2) ≈ −1/ν``; that bias is removed from ``log S0`` (it is 0.7 %
    for a 20 km profile, 3 % for 5 km).
    """
    dx = _as_step(spatial_step_m)
    h = _as_heights(heights)
    lo, hi = check_band(band_per_m, dx)
    if not math.isfinite(waviness):
        raise ValueError(f"waviness must be finite, got {waviness!r}")
    length_m = h.size * dx
    seg = _s0_segment_length(lo, length_m) if segment_length_m is None else segment_length_m
    freq, psd, n_segments = _welch(h, dx, seg)
    inside = (freq >= lo) & (freq <= hi) & (psd > 0.0)
    if np.count_nonzero(inside) < 3:
        raise ValueError(
            f"fewer than 3 PSD bins inside band {band_per_m}; use a longer segment_length_m"
        )
    x = np.log(freq[inside] / N0_PER_M)
    y = np.log(psd[inside])
    weight = 1.0 / freq[inside]
    weight /= weight.sum()
    if fit_waviness:
        x_mean = float(weight @ x)
        y_mean = float(weight @ y)
        slope = float(weight @ ((x - x_mean) * (y - y_mean))) / float(weight @ (x - x_mean) ** 2)
        w_fit = -slope
        log_s0 = y_mean - slope * x_mean
    else:
        w_fit = float(waviness)
        log_s0 = float(weight @ (y + w_fit * x))
    nu = _welch_dof(n_segments, round(seg / dx))
    log_s0 -= float(scipy.special.digamma(nu / 2.0) - math.log(nu / 2.0))
    s0 = math.exp(log_s0)
    return S0Fit(s0=s0, waviness=w_fit, band_per_m=(lo, hi), iso_class=iso8608_class(s0))


# --------------------------------------------------------------------------------------------
# θ


def band_limit(
    heights: npt.ArrayLike, spatial_step_m: float, band_per_m: tuple[float, float]
) -> FloatArray:
    """Band-limit a profile with a zero-phase FFT filter.

    Parameters
    ----------
    heights : array_like of float, shape (n,)
        Elevation, m.
    spatial_step_m : float
        Sampling step Δx, m.
    band_per_m : tuple of float
        Pass band (lower, upper), cycles/m; everything outside is removed.

    Returns
    -------
    numpy.ndarray of float64, shape (n,)
        The band-limited profile, m.

    Notes
    -----
    The straight line joining the first and last samples is subtracted first: it carries no energy
    in the band away from the ends, and without it the FFT's periodic extension would see a step
    from the last sample back to the first, whose ``1/n`` spectrum would leak into the band and
    inflate the end sections. Both ends are then zero, so zero-padding to a fast FFT length adds
    no step either.
    """
    dx = _as_step(spatial_step_m)
    h = _as_heights(heights)
    lo, hi = check_band(band_per_m, dx)
    n = h.size
    ramp = np.linspace(h[0], h[-1], n)
    n_fft = scipy.fft.next_fast_len(n, real=True)
    spectrum = scipy.fft.rfft(h - ramp, n_fft, workers=1)
    freq = scipy.fft.rfftfreq(n_fft, d=dx)
    spectrum[(freq < lo) | (freq > hi)] = 0.0
    out: FloatArray = scipy.fft.irfft(spectrum, n_fft, workers=1, overwrite_x=True)[:n]
    return out


@dataclass(frozen=True)
class ThetaBiasModel:
    """How the section-variance estimator distorts the ratios, computed from the PSD shape.

    Attributes
    ----------
    leakage_weights : numpy.ndarray of float64, shape (2D + 1,)
        ``W_d``: share of the expected band-limited variance of a section that comes from the
        section d places away, d = −D … D.
    far_weight : float
        Share from sections further than D (``1 − Σ W_d``); `_predicted_log_moment` spreads it
        evenly over the profile.
    dof : float
        Equivalent degrees of freedom ν of one section's variance estimate.
    """

    leakage_weights: FloatArray
    far_weight: float
    dof: float


@lru_cache(maxsize=32)
def theta_bias_model(
    spatial_step_m: float,
    section_samples: int,
    band_per_m: tuple[float, float],
    waviness: float = 2.0,
    *,
    reach: int = 4,
) -> ThetaBiasModel:
    """Leakage weights and degrees of freedom of band-limited section variances.

    Parameters
    ----------
    spatial_step_m : float
        Sampling step Δx, m.
    section_samples : int
        Samples per section S.
    band_per_m : tuple of float
        Band the profile is limited to before taking section variances, cycles/m.
    waviness : float
        PSD exponent w assumed inside the band.
    reach : int
        Number D of neighbouring sections on each side given their own weight.

    Returns
    -------
    ThetaBiasModel

    Notes
    -----
    The generator writes the band-limited profile as ``y = g ⊛ m`` with ``m_i = sqrt(r_j(i)) w_i``
    (white noise scaled per section) and ``g`` the zero-phase kernel of amplitude ``n^(-w/2)``
    inside the band. Given the ratios, the expected variance of section j is then
    ``Σ_d W_d r_{j−d}`` with

    ``W_d = (1/S) Σ_τ max(0, S − |τ − dS|) ĝ²(τ)``, ``ĝ² = g² / Σ g²``

    (the triangle counts the pairs of samples, one in section j, one in section j − d, τ apart).
    Given the ratios, a section variance is a quadratic form in Gaussians; its relative variance
    ``2/ν`` gives the equivalent degrees of freedom

    ``ν = S² / Σ_τ max(0, S − |τ|) ρ(τ)²``, ``ρ`` the autocorrelation of ``y``
    (inverse FFT of ``n^(-w)`` in the band).

    Both are computed on an FFT grid of 16 sections, long enough for the kernel's ``1/τ²`` tail.
    """
    s = int(section_samples)
    n_grid = scipy.fft.next_fast_len(16 * s, real=True)
    freq = scipy.fft.rfftfreq(n_grid, d=spatial_step_m)
    lo, hi = band_per_m
    inside = (freq >= lo) & (freq <= hi)
    amp = np.zeros(freq.size)
    amp[inside] = freq[inside] ** (-0.5 * waviness)
    kernel = scipy.fft.irfft(amp, n_grid)
    g2 = kernel * kernel
    g2 /= g2.sum()
    acf = scipy.fft.irfft(amp * amp, n_grid)
    acf /= acf[0]
    lag = np.arange(n_grid)
    lag = np.where(lag > n_grid // 2, lag - n_grid, lag)
    weights = np.array(
        [np.sum(np.maximum(0, s - np.abs(lag - d * s)) * g2) / s for d in range(-reach, reach + 1)]
    )
    dof = s * s / float(np.sum(np.maximum(0, s - np.abs(lag)) * acf * acf))
    weights.flags.writeable = False
    return ThetaBiasModel(
        leakage_weights=weights, far_weight=max(0.0, 1.0 - float(weights.sum())), dof=dof
    )


def expected_log_gamma_mixture(
    theta: float, weights: npt.ArrayLike, counts: npt.ArrayLike | None = None
) -> float:
    """Return ``E[log X]`` for ``X = Σ_k w_k Σ_{i ≤ m_k} r_ki``, all r i.i.d. Gamma(θ, 1/θ).

    Parameters
    ----------
    theta : float
        Gamma shape θ (> 0).
    weights : array_like of float, shape (K,)
        Weights ``w_k`` (> 0).
    counts : array_like of float, shape (K,), optional
        Multiplicities ``m_k`` (default 1 each).

    Returns
    -------
    float

    Notes
    -----
    Frullani: ``log x = ∫_0^∞ (e^{-t} − e^{-tx}) dt / t``, hence
    ``E log X = ∫_0^∞ (e^{-t} − E e^{-tX}) dt / t`` with the exact Laplace transform
    ``E e^{-tX} = Π_k (1 + t w_k / θ)^{-θ m_k}``, integrated over ``u = log t`` by the trapezoidal
    rule. The integrand is analytic in the strip ``|Im u| < π`` (the nearest singularity of
    ``(1 + e^u w/θ)^{-θ}`` is at ``Im u = π``), so the error of step h is ~``exp(-2π²/h)``: 1e-170
    for h = 0.05, far below rounding. One weight gives ``ψ(θ) − log θ``; N weights 1/N give
    ``ψ(Nθ) − log(Nθ)``.
    """
    w = np.asarray(weights, dtype=np.float64)
    m = np.ones_like(w) if counts is None else np.asarray(counts, dtype=np.float64)
    keep = (w > 0.0) & (m > 0.0)
    log_w = np.log(w[keep] / theta)
    m = m[keep]

    def log_laplace(u: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        # log E e^{-tX} at t = e^u; log1p(t w/θ) = logaddexp(0, u + log(w/θ)) never overflows.
        softplus = np.logaddexp(0.0, u[:, None] + log_w[None, :])
        out: npt.NDArray[np.float64] = -theta * (softplus @ m)
        return out

    # Upper limit where the transform has died out (e^-40); small θ decays slowly in log t.
    u_max = 8.0
    while log_laplace(np.array([u_max]))[0] > -40.0 and u_max < 1e5:
        u_max *= 2.0
    step = 0.05
    u = np.arange(-60.0, u_max + step, step)
    first = np.exp(-np.exp(np.minimum(u, 6.0)))
    first[u >= 6.0] = 0.0  # e^{-e^6} = e^{-403}
    integrand = first - np.exp(log_laplace(u))
    return float(step * (integrand.sum() - 0.5 * (integrand[0] + integrand[-1])))


def _predicted_log_moment(theta: float, model: ThetaBiasModel, n_sections: int) -> float:
    """Return the expected ``−mean_j log r̂_j`` of the estimator when the true shape is θ.

    ``r̂_j = v_j / v̄`` with ``v_j = X_j e_j``: ``X_j = Σ_d W_d r_{j−d} + c r̄`` the expected
    section variance given the ratios (the far weight c sees the profile's mean ratio r̄) and
    ``e_j ~ Gamma(ν/2, 2/ν)`` its sampling noise. By linearity of expectation

    ``E[−mean log r̂] = −E log X_j − E log e_j + E log v̄``:

    - ``X_j = Σ_d (W_d + c/N) r_{j−d} + (c/N) Σ_{other sections} r``, a weighted sum of
      independent gammas, so ``E log X_j`` is exact (`expected_log_gamma_mixture`);
    - ``E log e_j = ψ(ν/2) − log(ν/2)``;
    - ``v̄ ≈ r̄ · (1 + noise)``, ``r̄ ~ Gamma(Nθ, 1/(Nθ))``: ``E log r̄ = ψ(Nθ) − log(Nθ)``, and the
      noise of the mean lowers the log by half its relative variance,
      ``(1/ν) Σ X² / (Σ X)² ≈ (1/ν)(1 + 1/θ)/(N + 1/θ)`` (1/(νN) for large θ, 1/ν when one section
      dominates).
    """
    n = int(n_sections)
    # A profile of N sections has at most (N − 1)/2 neighbours on each side of the middle one;
    # weights further out join the far weight, which is spread over the whole profile.
    full = np.asarray(model.leakage_weights)
    reach = min(full.size // 2, (n - 1) // 2)
    centre = full.size // 2
    near = full[centre - reach : centre + reach + 1]
    far = model.far_weight + float(full.sum() - near.sum())
    local = near + far / n
    weights = np.append(local, far / n)
    counts = np.append(np.ones(local.size), float(n - local.size))
    log_x = expected_log_gamma_mixture(theta, weights, counts)
    nu = model.dof
    log_e = float(scipy.special.digamma(nu / 2.0)) - math.log(nu / 2.0)
    log_mean = float(scipy.special.digamma(n * theta)) - math.log(n * theta)
    log_mean -= (1.0 / nu) * (1.0 + 1.0 / theta) / (n + 1.0 / theta)
    return -log_x - log_e + log_mean


def _gamma_shape_ml(log_moment: float) -> float:
    """Solve ``log θ − ψ(θ) = log_moment`` (gamma ML with mean 1); ``inf`` when ≤ 0."""
    lo, hi = THETA_BRACKET

    def f(t: float) -> float:
        return math.log(t) - float(scipy.special.digamma(t)) - log_moment

    if f(hi) >= 0.0:
        return math.inf
    if f(lo) <= 0.0:
        return lo
    from scipy.optimize import brentq

    return float(brentq(f, lo, hi, xtol=1e-12, rtol=1e-10))


@dataclass(frozen=True)
class ThetaEstimate:
    """Gamma shape θ of the section variances of a profile.

    Attributes
    ----------
    theta : float
        Bias-corrected estimate (``inf`` if the sections vary no more than sampling noise).
    section_ratios : numpy.ndarray of float64, shape (n_sections,)
        Band-limited section variances normalised to mean 1.
    n_sections : int
        Number of complete sections used.
    band_per_m : tuple of float
        Band the profile was limited to, cycles/m.
    theta_uncorrected : float
        Plain gamma ML estimate from ``section_ratios``.
    section_variance_m2 : numpy.ndarray of float64, shape (n_sections,)
        Band-limited variance of each section, m².
    log_moment : float
        ``−mean_j log r̂_j``, the statistic both estimates solve for.
    dof : float
        Equivalent degrees of freedom of one section variance (`theta_bias_model`).
    leakage_weights : numpy.ndarray of float64
        ``W_d`` of `theta_bias_model`, d = −D … D.
    """

    theta: float
    section_ratios: FloatArray
    n_sections: int
    band_per_m: tuple[float, float]
    theta_uncorrected: float
    section_variance_m2: FloatArray
    log_moment: float
    dof: float
    leakage_weights: FloatArray = field(repr=False)


def estimate_theta(
    heights: npt.ArrayLike,
    spatial_step_m: float,
    *,
    section_length_m: float = 200.0,
    band_per_m: tuple[float, float] = (0.05, 1.0),
    waviness: float = 2.0,
    correct_bias: bool = True,
) -> ThetaEstimate:
    """Estimate θ, the gamma shape of the section variance ratios, from a profile.

    Parameters
    ----------
    heights : array_like of float, shape (n,)
        Elevation, m.
    spatial_step_m : float
        Sampling step Δx, m.
    section_length_m : float
        Section length, m; only complete sections (from the first sample) are used.
    band_per_m : tuple of float
        Band the profile is limited to before taking section variances, cycles/m.
    waviness : float
        PSD exponent assumed inside the band by the bias correction.
    correct_bias : bool
        If False, ``theta`` is the plain ML estimate.

    Returns
    -------
    ThetaEstimate

    Raises
    ------
    ValueError
        On invalid heights or step, a band outside (0, Nyquist], a section shorter than one
        wavelength of the band's lower edge, fewer than 2 complete sections, or a profile whose
        band-limited variance is zero in some section.

    Notes
    -----
    Section variances ``v_j = mean(y²)`` of the band-limited profile y are normalised,
    ``r̂_j = v_j / mean(v)``, and gamma ML with the mean fixed at 1 solves
    ``log θ − ψ(θ) = −mean_j log r̂_j``. Two effects distort ``r̂``:

    - the kernel of the band-limited profile straddles section ends, so ``r̂_j`` is a weighted
      mean of neighbouring ratios, which hides near-zero ratios and reads θ too high
      (θ = 0.6 reads ≈ 0.72 over 0.05–1 m⁻¹);
    - each ``v_j`` has only ν ≈ 58 equivalent degrees of freedom (200 m, 0.05–1 m⁻¹), which
      adds dispersion and reads θ too low (dominant at large θ).

    `theta_bias_model` computes both from the PSD shape. The corrected θ solves
    ``E_θ[−mean log r̂] = −mean log r̂`` with the expectation of `_predicted_log_moment`
    (a Laplace-transform integral, no simulation), which also accounts for the normalisation by
    the profile's own mean (the plain ML reads θ high on few sections). Its residual bias,
    measured on profiles never used to build it, is in ``docs/road_model.md``.
    """
    dx = _as_step(spatial_step_m)
    h = _as_heights(heights)
    lo, hi = check_band(band_per_m, dx)
    length = float(section_length_m)
    if not math.isfinite(length) or length <= 0.0:
        raise ValueError(f"section_length_m must be a finite positive number, got {length!r}")
    if length * lo < 1.0:
        raise ValueError(
            f"section_length_m={length} is shorter than the longest wavelength of the band "
            f"({1.0 / lo:g} m): section variances would not resolve it"
        )
    if not math.isfinite(waviness):
        raise ValueError(f"waviness must be finite, got {waviness!r}")
    bounds = section_bounds(h.size, length, dx)
    sizes = np.diff(bounds)
    nominal = round(length / dx)
    complete = int(np.count_nonzero(sizes >= nominal - 1))
    if complete < 2:
        raise ValueError(
            f"profile of {h.size * dx:g} m holds {complete} complete section(s) of {length:g} m; "
            "θ needs at least 2"
        )
    y = band_limit(h, dx, (lo, hi))
    squares = y * y
    cumulative = np.concatenate(([0.0], np.cumsum(squares)))
    starts, ends = bounds[:complete], bounds[1 : complete + 1]
    variance = (cumulative[ends] - cumulative[starts]) / (ends - starts)
    if np.any(variance <= 0.0):
        raise ValueError("a section has zero band-limited variance: θ is undefined")
    ratios = variance / variance.mean()
    log_moment = -float(np.mean(np.log(ratios)))
    theta_raw = _gamma_shape_ml(log_moment)

    model = theta_bias_model(dx, nominal, (lo, hi), float(waviness))
    theta = theta_raw
    if correct_bias:
        theta = _corrected_theta(log_moment, model, complete)
    ratios.flags.writeable = False
    variance.flags.writeable = False
    return ThetaEstimate(
        theta=theta,
        section_ratios=ratios,
        n_sections=complete,
        band_per_m=(lo, hi),
        theta_uncorrected=theta_raw,
        section_variance_m2=variance,
        log_moment=log_moment,
        dof=model.dof,
        leakage_weights=model.leakage_weights,
    )


def _corrected_theta(log_moment: float, model: ThetaBiasModel, n_sections: int) -> float:
    """θ whose predicted log-moment equals the observed one.

    The prediction decreases with θ over the useful range but flattens (and may turn) at very
    small θ, where a single section dominates the profile's mean. So the root is bracketed by
    walking down from the top of `THETA_BRACKET` by factors of 2: ``inf`` if the observed value is
    below the prediction at the top (noise explains all the dispersion), the smallest θ reached
    if the prediction never gets up to the observed value.
    """
    lo, hi = THETA_BRACKET

    def f(t: float) -> float:
        return _predicted_log_moment(t, model, n_sections) - log_moment

    upper, f_upper = hi, f(hi)
    if f_upper >= 0.0:
        return math.inf
    while upper > lo:
        lower = max(upper / 2.0, lo)
        f_lower = f(lower)
        if f_lower >= 0.0:
            from scipy.optimize import brentq

            return float(brentq(f, lower, upper, xtol=1e-12, rtol=1e-9))
        if f_lower < f_upper:  # past the maximum without reaching the observed value
            return upper
        upper, f_upper = lower, f_lower
    return lo


# --------------------------------------------------------------------------------------------
# all statistics of a profile


@dataclass(frozen=True)
class ProfileStatistics:
    """Road-model parameters and roughness statistics identified from one profile.

    Attributes
    ----------
    s0 : float
        ISO 8608 roughness coefficient, m³.
    waviness : float
        PSD exponent w.
    iso_class : str
        ISO 8608 class.
    theta : float
        Bias-corrected gamma shape of the section variances.
    iri_m_per_km : float
        International Roughness Index of the whole profile, m/km.
    section_variance_m2 : numpy.ndarray of float64, shape (n_sections,)
        Variance of each complete section of the profile band-limited to ``band_per_m``, m².
    section_iri_m_per_km : numpy.ndarray of float64, shape (n_sections,)
        IRI of each complete section, m/km.
    length_m : float
        Profile length ``n · Δx``, m.
    section_length_m : float
        Section length used, m.
    band_per_m : tuple of float
        Band of the S0 fit and of the band-limited section variances, cycles/m.
    theta_uncorrected : float
        Plain gamma ML estimate of θ (no bias correction; the correction assumes the
        generator's section grid, which a recording's sections do not follow).
    """

    s0: float
    waviness: float
    iso_class: str
    theta: float
    iri_m_per_km: float
    section_variance_m2: FloatArray
    section_iri_m_per_km: FloatArray
    length_m: float
    section_length_m: float = 200.0
    band_per_m: tuple[float, float] = (0.05, 1.0)
    theta_uncorrected: float = math.nan


def identify_profile(
    heights: npt.ArrayLike,
    spatial_step_m: float,
    *,
    section_length_m: float = 200.0,
    band_per_m: tuple[float, float] = (0.05, 1.0),
    fit_waviness: bool = False,
) -> ProfileStatistics:
    """Identify S0, w, θ and the IRI of a profile.

    Parameters
    ----------
    heights : array_like of float, shape (n,)
        Elevation, m.
    spatial_step_m : float
        Sampling step Δx, m.
    section_length_m : float
        Section length for θ and the per-section statistics, m.
    band_per_m : tuple of float
        Band of the S0 fit and of the section variances, cycles/m.
    fit_waviness : bool
        Fit w too (the θ correction then assumes the fitted w).

    Returns
    -------
    ProfileStatistics

    Raises
    ------
    ValueError
        As `fit_s0`, `estimate_theta` and `roadload._iri.iri`.
    """
    dx = _as_step(spatial_step_m)
    h = _as_heights(heights)
    fit = fit_s0(h, dx, band_per_m=band_per_m, fit_waviness=fit_waviness)
    est = estimate_theta(
        h, dx, section_length_m=section_length_m, band_per_m=band_per_m, waviness=fit.waviness
    )
    roughness = iri(h, dx, segment_length_m=section_length_m)
    section_iri = roughness.segment_m_per_km[: est.n_sections]
    return ProfileStatistics(
        s0=fit.s0,
        waviness=fit.waviness,
        iso_class=fit.iso_class,
        theta=est.theta,
        iri_m_per_km=roughness.overall_m_per_km,
        section_variance_m2=est.section_variance_m2,
        section_iri_m_per_km=section_iri,
        length_m=h.size * dx,
        section_length_m=float(section_length_m),
        band_per_m=est.band_per_m,
        theta_uncorrected=est.theta_uncorrected,
    )
