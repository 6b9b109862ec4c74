"""Road model: ISO 8608 displacement spectrum, piecewise-stationary gamma-modulated profiles.

The model (METHOD.md §2): a road profile is a zero-mean Gaussian process whose one-sided
displacement PSD is ``Gd(n) = S0 · (n/n0)^(-w)`` inside a spatial-frequency band and zero outside;
the profile is split into sections of equal length whose variance is scaled by independent ratios
``r_j ~ Gamma(θ, 1/θ)`` (mean 1).

Generation scales white noise by ``sqrt(r_j)`` section by section and *then* shapes it with a
zero-phase FFT filter. The paper weights the sections of a finished profile instead; that puts
elevation steps at the section ends which rainflow counting reads as huge cycles, so this module
deliberately departs from the paper's wording (see ``docs/road_model.md``).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from types import MappingProxyType
from typing import Any, Final, Literal

import numpy as np
import numpy.typing as npt
import scipy.fft

__all__ = [
    "ISO_CLASS_BOUNDS",
    "ISO_CLASS_GEOMETRIC_MEAN",
    "N0_PER_M",
    "RoadProfile",
    "generate_profile",
    "iso8608_class",
    "iso8608_psd",
]

FloatArray = npt.NDArray[np.float64]
HeightArray = npt.NDArray[np.floating[Any]]

N0_PER_M: float = 0.1
"""Reference spatial frequency n0 of ISO 8608, cycles/m."""

_ISO_LETTERS: Final[tuple[str, ...]] = ("A", "B", "C", "D", "E", "F", "G", "H")

# ISO 8608 classes step by a factor 4 in Gd(n0) (a factor 2 in amplitude): class A ends at
# 32e-6 m³, B at 128e-6 m³, ... Powers of two times the literal keep the boundaries bit-exact
# (scaling a double by 2^k is exact), so 32e-6 itself is the first value of class B.
ISO_CLASS_BOUNDS: Final[Mapping[str, tuple[float, float]]] = MappingProxyType(
    {
        letter: (
            0.0 if k == 0 else 32e-6 * 4.0 ** (k - 1),
            math.inf if k == len(_ISO_LETTERS) - 1 else 32e-6 * 4.0**k,
        )
        for k, letter in enumerate(_ISO_LETTERS)
    }
)
"""ISO 8608 classes: letter -> (lower, upper) bound of Gd(n0), m³; the lower bound is included."""

ISO_CLASS_GEOMETRIC_MEAN: Final[Mapping[str, float]] = MappingProxyType(
    {letter: 16e-6 * 4.0**k for k, letter in enumerate(_ISO_LETTERS)}
)
"""ISO 8608 geometric mean of Gd(n0) of each class (16e-6, 64e-6, 256e-6, ... m³)."""


def _check_positive(name: str, value: float) -> float:
    """Return ``value`` as a float or raise ValueError unless it is finite and > 0."""
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")
    return value


def check_band(
    band_per_m: tuple[float, float], spatial_step_m: float, *, name: str = "band_per_m"
) -> tuple[float, float]:
    """Validate a spatial-frequency band against the Nyquist frequency of a spatial step.

    Parameters
    ----------
    band_per_m : tuple of float
        (lower, upper) edge of the band, cycles/m.
    spatial_step_m : float
        Sampling step, m; the Nyquist frequency is ``1 / (2 · spatial_step_m)``.
    name : str
        Parameter name used in error messages.

    Returns
    -------
    tuple of float
        The band as a pair of floats.

    Raises
    ------
    ValueError
        Unless ``0 < lower < upper <= Nyquist``.
    """
    try:
        lo, hi = (float(v) for v in band_per_m)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be a pair (lower, upper) in cycles/m, got {band_per_m!r}"
        ) from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or not 0.0 < lo < hi:
        raise ValueError(f"{name} must satisfy 0 < lower < upper, got {band_per_m!r}")
    nyquist = 0.5 / spatial_step_m
    if hi > nyquist * (1.0 + 1e-12):
        raise ValueError(
            f"{name} upper edge {hi} 1/m is above the Nyquist frequency {nyquist} 1/m "
            f"of spatial_step_m={spatial_step_m}"
        )
    return lo, hi


def iso8608_psd(
    n: npt.ArrayLike, s0: float, *, n0: float = N0_PER_M, waviness: float = 2.0
) -> FloatArray:
    """Return the ISO 8608 one-sided displacement PSD ``Gd(n) = S0 · (n/n0)^(-w)``.

    Parameters
    ----------
    n : array_like of float
        Spatial frequencies, cycles/m, all > 0.
    s0 : float
        Roughness coefficient ``Gd(n0)``, m³.
    n0 : float
        Reference spatial frequency, cycles/m (ISO 8608: 0.1).
    waviness : float
        Exponent w (ISO 8608: 2).

    Returns
    -------
    numpy.ndarray of float64
        ``Gd(n)`` in m³ (m² per cycle/m), same shape as ``n``. No band limit is applied.

    Raises
    ------
    ValueError
        If ``s0`` or ``n0`` is not finite and positive, ``waviness`` is not finite, or any ``n`` is
        not finite and positive (the spectrum is infinite at n = 0).
    """
    s0 = _check_positive("s0", s0)
    n0 = _check_positive("n0", n0)
    if not math.isfinite(waviness):
        raise ValueError(f"waviness must be finite, got {waviness!r}")
    freq = np.asarray(n, dtype=np.float64)
    if not np.all(np.isfinite(freq)) or np.any(freq <= 0.0):
        raise ValueError("spatial frequencies n must be finite and > 0 (Gd is infinite at n = 0)")
    out: FloatArray = s0 * (freq / n0) ** (-float(waviness))
    return out


def iso8608_class(s0: float) -> str:
    """Return the ISO 8608 roughness class ("A" ... "H") of a roughness coefficient.

    Parameters
    ----------
    s0 : float
        ``Gd(n0)``, m³.

    Returns
    -------
    str
        The class whose bounds in `ISO_CLASS_BOUNDS` hold ``s0`` (lower bound included).

    Raises
    ------
    ValueError
        If ``s0`` is not finite and positive.
    """
    s0 = _check_positive("s0", s0)
    for letter, (lower, upper) in ISO_CLASS_BOUNDS.items():
        if lower <= s0 < upper:
            return letter
    raise AssertionError("unreachable: the classes cover (0, inf)")  # pragma: no cover


@dataclass(frozen=True)
class RoadProfile:
    """A sampled road profile and the section ratios it was generated with.

    Attributes
    ----------
    heights : numpy.ndarray of float64 (or float32)
        Elevation, m, shape (n,), sample i at distance ``i · spatial_step_m``. float64 unless
        `generate_profile` was asked for ``dtype=np.float32``.
    spatial_step_m : float
        Sampling step Δx, m.
    section_length_m : float
        Length of a stationary section, m.
    section_ratios : numpy.ndarray of float64
        Variance ratio r_j of each section overlapping the profile, shape (n_sections,);
        ones for a stationary profile.
    """

    heights: HeightArray
    spatial_step_m: float
    section_length_m: float
    section_ratios: FloatArray

    def __post_init__(self) -> None:
        if self.heights.ndim != 1:
            raise ValueError(f"heights must be 1-D, got shape {self.heights.shape}")
        if self.section_ratios.ndim != 1:
            raise ValueError(f"section_ratios must be 1-D, got shape {self.section_ratios.shape}")
        _check_positive("spatial_step_m", self.spatial_step_m)
        _check_positive("section_length_m", self.section_length_m)

    @property
    def distance_m(self) -> FloatArray:
        """Distance of each sample from the start, m, shape (n,)."""
        out: FloatArray = np.arange(self.heights.size, dtype=np.float64) * self.spatial_step_m
        return out

    @property
    def length_m(self) -> float:
        """Profile length ``n · Δx``, m (each sample stands for one step)."""
        return float(self.heights.size * self.spatial_step_m)

    @property
    def n_sections(self) -> int:
        """Number of sections overlapping the profile (the last one may be partial)."""
        return int(self.section_ratios.size)


@lru_cache(maxsize=16)
def _unit_amplitude(
    n_fft: int,
    spatial_step_m: float,
    band_per_m: tuple[float, float],
    waviness: float,
    single: bool,
) -> npt.NDArray[np.floating]:
    """Filter amplitude ``|H(n_k)|`` for S0 = 1 m³ on the rFFT grid, zero outside the band.

    Cached because a campaign generates hundreds of profiles with the same grid; the array is
    made read-only so that a cached value can never be altered by a caller.
    """
    freq = scipy.fft.rfftfreq(n_fft, d=spatial_step_m)
    lo, hi = band_per_m
    inside = (freq >= lo) & (freq <= hi)
    amp = np.zeros(freq.size, dtype=np.float64)
    # White noise of unit variance has the one-sided PSD 2Δx; |H|² · 2Δx = Gd.
    amp[inside] = np.sqrt(
        iso8608_psd(freq[inside], 1.0, waviness=waviness) / (2.0 * spatial_step_m)
    )
    out = amp.astype(np.float32) if single else amp
    out.flags.writeable = False
    return out


class _Scratch(threading.local):
    """Per-thread scratch buffers of the generator, reused from one profile to the next.

    Fresh multi-megabyte arrays cost page faults on first touch (about 1.3 ms of the ~11 ms of a
    20 km profile on the reference machine); reusing the noise and work buffers removes them.
    Only the most recent size is kept, so memory stays bounded (12 MB for a 50 km profile).
    """

    def __init__(self) -> None:
        self.work: npt.NDArray[np.floating] = np.empty(0)

    def buffer(self, size: int, dtype: type[np.floating]) -> npt.NDArray[np.floating]:
        if self.work.size != size or self.work.dtype != dtype:
            self.work = np.empty(size, dtype=dtype)
        return self.work


_SCRATCH = _Scratch()


_FFT_FACTORS = (1, 3, 5, 9, 15, 25)


def fft_length(n: int) -> int:
    """Return the FFT length used for an ``n``-sample profile: the smallest ``2^a · c >= n``.

    ``c`` is one of 1, 3, 5, 9, 15, 25. Such lengths are mostly radix-2 and measured faster than
    scipy's ``next_fast_len``, which accepts any 2·3·5·7·11-smooth length: for a 20 km profile at
    0.05 m (n = 400 000 = 2^7·5^5) a single-precision rfft/irfft pair takes 4.9 ms at
    409 600 = 2^14·25 against 5.6 ms at 400 000 on the reference machine.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    best = 1 << max(0, (n - 1).bit_length())
    for c in _FFT_FACTORS[1:]:
        a = max(0, math.ceil(math.log2(n / c)))
        while c << a < n:  # guard the float log against rounding
            a += 1
        best = min(best, c << a)
    return best


def section_bounds(
    n_samples: int, section_length_m: float, spatial_step_m: float
) -> npt.NDArray[np.intp]:
    """Sample indices where sections start, plus the end, covering ``n_samples`` samples.

    Parameters
    ----------
    n_samples : int
        Number of samples to cover.
    section_length_m, spatial_step_m : float
        Section length and sampling step, m.

    Returns
    -------
    numpy.ndarray of intp
        Shape (n_sections + 1,): section j holds samples ``bounds[j]:bounds[j + 1]``. Boundaries
        are ``round(j · L / Δx)``, so the sections keep their nominal length on average when
        ``L / Δx`` is not an integer; the last section may be partial.
    """
    per_section = section_length_m / spatial_step_m
    n_sections = max(1, math.ceil(n_samples / per_section - 1e-9))
    bounds = np.rint(np.arange(n_sections + 1) * per_section).astype(np.intp)
    bounds[-1] = n_samples
    out: npt.NDArray[np.intp] = np.minimum(bounds, n_samples)
    return out


def generate_profile(
    s0: float,
    theta: float,
    length_m: float,
    rng: np.random.Generator,
    *,
    spatial_step_m: float = 0.05,
    band_per_m: tuple[float, float] = (0.01, 10.0),
    section_length_m: float = 200.0,
    stationary: bool = False,
    waviness: float = 2.0,
    precision: Literal["single", "double"] = "single",
    dtype: npt.DTypeLike = np.float64,
) -> RoadProfile:
    """Generate one piecewise-stationary road profile.

    Parameters
    ----------
    s0 : float
        Roughness coefficient ``Gd(n0)``, m³ (> 0).
    theta : float
        Gamma shape θ of the section variance ratios (> 0); unused when ``stationary``.
    length_m : float
        Profile length, m; the profile has ``n = round(length_m / spatial_step_m)`` samples.
    rng : numpy.random.Generator
        Source of all random draws (see Notes for their order).
    spatial_step_m : float
        Sampling step Δx, m.
    band_per_m : tuple of float
        Spatial-frequency band (lower, upper), cycles/m, where the PSD is non-zero; the upper edge
        may not exceed the Nyquist frequency ``1 / (2Δx)`` and ``length_m`` must hold at least one
        wavelength of the lower edge.
    section_length_m : float
        Length of a stationary section, m (>= Δx).
    stationary : bool
        If True every ratio is 1 and no gamma draw is made.
    waviness : float
        Exponent w of the PSD.
    precision : {"single", "double"}
        Floating-point precision of the FFT filter. ``"single"`` (default) is about 30 % faster;
        its error is ~3e-7 of the profile's standard deviation (``docs/road_model.md``).
    dtype : {numpy.float64, numpy.float32}
        dtype of the returned heights. float64 (default) casts the single-precision FFT output
        into a new array. float32 with ``precision="single"`` hands over the FFT output itself,
        the very values the float64 default holds, without that 3.2 MB write; a consumer that
        reads float32 (``roadload._fused.simulate_damage``) saves the pass. With
        ``precision="double"`` float32 rounds the heights.

    Returns
    -------
    RoadProfile
        Heights (read-only, of ``dtype``, shape (n,)) and the ratios of the sections that overlap
        them.

    Raises
    ------
    ValueError
        On a non-finite or non-positive ``s0``, ``theta``, ``length_m``, ``spatial_step_m`` or
        ``section_length_m``, a band outside (0, Nyquist], or a profile too short for the band.

    Notes
    -----
    With ``n`` samples and ``M = fft_length(n)``:

    1. ``r = rng.gamma(θ, 1/θ, J)`` for the ``J`` sections that cover the ``M`` samples (skipped
       when stationary). The ratios are *not* renormalised, so ``E[r_j] = 1`` holds over the
       ensemble, not within each profile.
    2. ``w = rng.standard_normal(M, dtype)`` (float32 draws for ``precision="single"``, float64
       for ``"double"``); ``w_i ← sqrt(S0 · r_j) · w_i`` for sample i in section j.
    3. ``h = IRFFT(|H(n_k)| · RFFT(w))`` with ``|H(n_k)| = sqrt(Gd(n_k; S0=1) / (2Δx))`` for
       ``n_k = k / (MΔx)`` inside the band and 0 outside; the first ``n`` samples are kept.

    Because ``E[r_j] = 1`` the modulated noise is still white with unit variance on average, so the
    expected PSD of ``h`` is exactly ``Gd`` inside the band. The filter is circular over ``M``
    samples, hence the end of the ``M``-sample profile joins its start smoothly. The same generator
    state always gives the same profile.
    """
    s0 = _check_positive("s0", s0)
    theta = float(theta)
    if math.isnan(theta) or theta <= 0.0 or (not stationary and math.isinf(theta)):
        raise ValueError(f"theta must be a finite positive number, got {theta!r}")
    length_m = _check_positive("length_m", length_m)
    spatial_step_m = _check_positive("spatial_step_m", spatial_step_m)
    section_length_m = _check_positive("section_length_m", section_length_m)
    if not math.isfinite(waviness):
        raise ValueError(f"waviness must be finite, got {waviness!r}")
    if precision not in ("single", "double"):
        raise ValueError(f"precision must be 'single' or 'double', got {precision!r}")
    try:
        out_dtype = np.dtype(dtype)
    except TypeError:
        raise ValueError(f"dtype must be float64 or float32, got {dtype!r}") from None
    if out_dtype not in (np.dtype(np.float64), np.dtype(np.float32)):
        raise ValueError(f"dtype must be float64 or float32, got {dtype!r}")
    if section_length_m < spatial_step_m:
        raise ValueError(
            f"section_length_m={section_length_m} is shorter than spatial_step_m={spatial_step_m}"
        )
    lo, hi = check_band(band_per_m, spatial_step_m)
    n = round(length_m / spatial_step_m)
    if n < 2 or n * spatial_step_m * lo < 1.0:
        raise ValueError(
            f"length_m={length_m} is too short: it must hold at least one wavelength of the band's "
            f"lower edge ({1.0 / lo:g} m) and two samples"
        )

    n_fft = fft_length(n)
    bounds = section_bounds(n_fft, section_length_m, spatial_step_m)
    n_sections_fft = bounds.size - 1
    if stationary:
        ratios = np.ones(n_sections_fft)
    else:
        ratios = rng.gamma(theta, 1.0 / theta, n_sections_fft)
    single = precision == "single"
    # Single precision draws float32 normals straight into the FFT buffer: the FFT is float32
    # anyway, and the float32 ziggurat plus no cast pass save ~0.8 ms of a 20 km profile.
    work = _SCRATCH.buffer(n_fft, np.float32 if single else np.float64)
    rng.standard_normal(dtype=work.dtype.type, out=work)  # = rng.standard_normal(M, dtype)

    amplitude = _unit_amplitude(n_fft, spatial_step_m, (lo, hi), float(waviness), single)
    scale = np.sqrt(s0 * ratios).astype(work.dtype)
    # Scale the noise section by section, in place.
    per_section = int(bounds[1] - bounds[0])
    regular = bool(np.all(np.diff(bounds[:-1]) == per_section)) if n_sections_fft > 1 else True
    full = (n_fft // per_section) if regular else 0
    if full:
        m = full * per_section
        w2 = work[:m].reshape(full, per_section)
        np.multiply(w2, scale[:full, None], out=w2)
        if m < n_fft:
            np.multiply(work[m:], scale[full], out=work[m:])
    else:
        np.multiply(work, np.repeat(scale, np.diff(bounds)), out=work)

    spectrum = scipy.fft.rfft(work, workers=1, overwrite_x=True)
    spectrum *= amplitude
    shaped = scipy.fft.irfft(spectrum, n_fft, workers=1, overwrite_x=True)
    # irfft returns a fresh array (never the scratch buffer), so the profile may own a view of it
    # when no cast is asked for; otherwise the cast makes a fresh array.
    heights = shaped[:n] if shaped.dtype == out_dtype else shaped[:n].astype(out_dtype)
    heights.flags.writeable = False

    n_kept = int(np.searchsorted(bounds[:-1], n, side="left"))
    kept_ratios = np.array(ratios[:n_kept], dtype=np.float64)
    kept_ratios.flags.writeable = False
    return RoadProfile(
        heights=heights,
        spatial_step_m=spatial_step_m,
        section_length_m=section_length_m,
        section_ratios=kept_ratios,
    )
