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

from roadload._jit import njit

__all__ = [
    "ISO_CLASS_BOUNDS",
    "ISO_CLASS_GEOMETRIC_MEAN",
    "N0_PER_M",
    "RoadProfile",
    "envelope_response",
    "generate_profile",
    "iso8608_class",
    "iso8608_psd",
    "standard_normals",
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
    envelope_m: float = 0.0,
) -> npt.NDArray[np.floating]:
    """Filter amplitude ``|H(n_k)|`` for S0 = 1 m³ on the rFFT grid, zero outside the band.

    With ``envelope_m > 0`` the amplitude is multiplied, in float64 before any rounding to
    float32, by the tyre-enveloping response `envelope_response` on the same grid; with 0 no
    multiply is made at all, so the amplitude is bit-identical to a point contact's.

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
    if envelope_m > 0.0:
        amp *= envelope_response(freq, envelope_m)
    out = amp.astype(np.float32) if single else amp
    out.flags.writeable = False
    return out


def _check_envelope(envelope_m: float) -> float:
    """Return ``envelope_m`` as a float or raise ValueError unless it is finite and >= 0."""
    try:
        value = float(envelope_m)
    except (TypeError, ValueError):
        raise ValueError(
            f"envelope_m (tyre contact length, m) must be a number, got {envelope_m!r}"
        ) from None
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(
            f"envelope_m (tyre contact length, m) must be finite and >= 0 "
            f"(0 = point contact), got {envelope_m!r}"
        )
    return value


def envelope_response(n_per_m: npt.ArrayLike, envelope_m: float) -> FloatArray:
    """Return the frequency response of the tyre-enveloping filter of contact length ``l``.

    The effective road under the tyre is the road averaged over the contact length with a
    triangular weight (the contact pressure rises linearly from the leading edge to the centre
    and falls to the trailing edge). That kernel is a boxcar of length ``l/2`` convolved with
    itself, hence

    ``H(n) = [sin(π n l / 2) / (π n l / 2)]²``,

    real, even in ``n`` and never negative: no wavelength has its sign flipped, unlike the
    ``sinc`` of a plain boxcar. ``H(0) = 1`` (the mean level passes), the first zero is at
    ``n = 2 / l`` and the envelope of the sidelobes falls as ``n⁻²``.

    Parameters
    ----------
    n_per_m : array_like of float
        Spatial frequencies, cycles/m (any sign; the response is even).
    envelope_m : float
        Contact length ``l``, m (finite, >= 0); 0 is a point contact, ``H = 1``.

    Returns
    -------
    numpy.ndarray of float64
        ``H(n)``, dimensionless, in [0, 1], same shape as ``n_per_m``.

    Raises
    ------
    ValueError
        If ``envelope_m`` is negative or not finite, or any frequency is not finite.

    Notes
    -----
    `generate_profile` applies this response on its rFFT grid, so there the filter is circular
    over the FFT length, exactly like the road's shaping filter: the trailing edge of the
    footprint at the start of the profile averages the end of the FFT-length signal.
    """
    length = _check_envelope(envelope_m)
    freq = np.asarray(n_per_m, dtype=np.float64)
    if not np.all(np.isfinite(freq)):
        raise ValueError("spatial frequencies n_per_m must be finite")
    # numpy's sinc is the normalised sin(πx)/(πx), with the removable singularity at 0 handled.
    # asarray: a scalar frequency still gives a (0-d) array, as documented
    out: FloatArray = np.asarray(np.sinc(freq * (0.5 * length)) ** 2, dtype=np.float64)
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


# ------------------------------------------------------------------------------------------------
# White noise: a 256-layer ziggurat on the raw 64-bit outputs of the bit generator
# ------------------------------------------------------------------------------------------------

ZIGGURAT_R: Final[float] = 3.6541528853610088
"""Start r of the ziggurat's tail (256 layers, the value numpy's ziggurat uses)."""


def _ziggurat_tables() -> tuple[FloatArray, npt.NDArray[np.int64], FloatArray]:
    """Return the layer tables ``(w, k, f)`` of the 256-layer ziggurat for N(0, 1).

    With ``f(x) = exp(-x²/2)`` and ``v = r f(r) + ∫_r^∞ f`` (the common layer area), the layer
    edges are ``x_1 = r``, ``x_{i+1} = sqrt(-2 log(v/x_i + f(x_i)))``, ``x_256 = 0``, and the
    base layer's pseudo-width ``x_0 = v / f(r)``. Layer i draws ``x = m · x_i / 2^23`` from a 23-bit
    integer m; it is inside the layer's core (accepted at once) when ``m < k_i = ⌊2^23 x_{i+1} /
    x_i⌋``. ``f`` holds ``f(x_i)`` for i = 0..256 (the wedge test of layer i uses f(x_i) and
    f(x_{i+1})).
    """
    r = ZIGGURAT_R
    v = r * math.exp(-0.5 * r * r) + math.sqrt(0.5 * math.pi) * math.erfc(r / math.sqrt(2.0))
    x = np.zeros(257)
    x[0] = v / math.exp(-0.5 * r * r)
    x[1] = r
    for i in range(1, 255):
        x[i + 1] = math.sqrt(-2.0 * math.log(v / x[i] + math.exp(-0.5 * x[i] * x[i])))
    # x[256] = 0: the top layer is the cap of the bell
    w = x[:256] / 2.0**23
    k = np.floor(x[1:] / x[:256] * 2.0**23).astype(np.int64)
    f = np.exp(-0.5 * x * x)
    for a in (w, k, f):
        a.flags.writeable = False
    return w, k, f


_ZIG_W, _ZIG_K, _ZIG_F = _ziggurat_tables()


@njit
def _word(raw: npt.NDArray[np.int64], p: int) -> int:  # pragma: no cover - compiled
    """Return 32-bit word p of the raw outputs: the low half of ``raw[p // 2]`` for even p."""
    return int((raw[p >> 1] >> (32 * (p & 1))) & 0xFFFFFFFF)


@njit
def _ziggurat_slow(
    raw: npt.NDArray[np.int64],
    word: int,
    n_words: int,
    b: int,
    w: FloatArray,
    k_core: npt.NDArray[np.int64],
    f: FloatArray,
) -> tuple[float, int]:  # pragma: no cover - compiled
    """Finish a ziggurat draw whose first word ``b`` fell outside its layer's core.

    Returns the signed normal and the next unread word, or ``(0.0, -1)`` when the words run out
    (the caller then restarts this draw from its first word with more words).
    """
    while True:
        i = b & 0xFF
        sign = 1.0 - 2.0 * float((b >> 8) & 1)
        m = b >> 9
        x = float(m) * w[i]
        if m < k_core[i]:
            return sign * x, word
        if i == 0:
            # Tail beyond r (Marsaglia 1964): t = -log(u1)/r, accept when -2 log(u2) > t².
            while True:
                if word + 2 > n_words:
                    return 0.0, -1
                u1 = (float(_word(raw, word) >> 8) + 0.5) * 2.0**-24
                u2 = (float(_word(raw, word + 1) >> 8) + 0.5) * 2.0**-24
                word += 2
                t = -math.log(u1) / 3.6541528853610088
                if -2.0 * math.log(u2) > t * t:
                    return sign * (3.6541528853610088 + t), word
        if word + 2 > n_words:
            return 0.0, -1
        # Wedge: a uniform height between f(x_i) and f(x_{i+1}) under the bell accepts x.
        u = float(_word(raw, word) >> 8) * 2.0**-24
        if f[i] + u * (f[i + 1] - f[i]) < math.exp(-0.5 * x * x):
            return sign * x, word + 1
        b = _word(raw, word + 1)  # rejected: a whole new draw
        word += 2


@njit
def _noise_kernel(
    raw: npt.NDArray[np.int64],
    word: int,
    out: npt.NDArray[np.floating[Any]],
    start: int,
    bounds: npt.NDArray[np.int64],
    scale: npt.NDArray[np.floating[Any]],
    w: FloatArray,
    k_core: npt.NDArray[np.int64],
    f: FloatArray,
) -> tuple[int, int]:  # pragma: no cover - compiled
    """Fill ``out[start:]`` with ``scale[j] · z``, z standard normals, j the section of the sample.

    Each normal is rounded to float32 before the scaling (so the double-precision generator sees
    the very normals of the single-precision one). Returns ``(i, word)``: ``i == out.size`` when
    done, otherwise the words ran out at sample i, whose draw starts again at ``word``.
    The sign is applied arithmetically: a branch on a random bit mispredicts half the time and
    costs more than the rest of the fast path.
    """
    n_words = 2 * raw.shape[0]
    n = out.shape[0]
    i = start
    j = 0
    while bounds[j + 1] <= i:
        j += 1
    while i < n:
        sc = scale[j]
        stop = min(bounds[j + 1], n)
        while i < stop:
            if word >= n_words:
                return i, word
            b = _word(raw, word)
            layer = b & 0xFF
            m = b >> 9
            v = float(m) * w[layer] * (1.0 - 2.0 * float((b >> 8) & 1))
            if m >= k_core[layer]:  # about 1.2 % of the draws
                v, nxt = _ziggurat_slow(raw, word + 1, n_words, b, w, k_core, f)
                if nxt < 0:
                    return i, word
                word = nxt
            else:
                word += 1
            out[i] = sc * np.float32(v)
            i += 1
        j += 1
    return i, word


# 32-bit words per normal: 1 + 0.012 (restarts, wedge and tail words) on average; the margin makes
# a refill rare, and a refill only appends the continuation of the same stream.
_WORDS_PER_NORMAL = 1.04


def _modulated_noise(
    rng: np.random.Generator,
    out: npt.NDArray[np.floating[Any]],
    bounds: npt.NDArray[np.integer[Any]],
    scale: npt.NDArray[np.floating[Any]],
) -> None:
    """Fill ``out`` with standard normals scaled by ``scale[j]`` over ``bounds[j]:bounds[j+1]``."""
    b = np.ascontiguousarray(bounds, dtype=np.int64)
    n = out.size
    raw = rng.bit_generator.random_raw(int(n * _WORDS_PER_NORMAL / 2) + 16).view(np.int64)
    i, word = _noise_kernel(raw, 0, out, 0, b, scale, _ZIG_W, _ZIG_K, _ZIG_F)
    while i < n:
        more = rng.bit_generator.random_raw(int((n - i) * _WORDS_PER_NORMAL / 2) + 64)
        raw = np.concatenate([raw[word >> 1 :], more.view(np.int64)])
        i, word = _noise_kernel(raw, word & 1, out, i, b, scale, _ZIG_W, _ZIG_K, _ZIG_F)


def standard_normals(
    rng: np.random.Generator, size: int, dtype: type[np.floating[Any]] = np.float32
) -> npt.NDArray[np.floating[Any]]:
    """Draw ``size`` standard normals with the profile generator's ziggurat.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the raw 64-bit outputs (``rng.bit_generator.random_raw``).
    size : int
        Number of normals.
    dtype : {numpy.float32, numpy.float64}
        Storage; the values are float32 normals in both cases.

    Returns
    -------
    numpy.ndarray, shape (size,)

    Notes
    -----
    Each 64-bit output holds two 32-bit words, the low half first. A draw takes one word: 8 bits
    pick one of 256 layers, 1 bit the sign, 23 bits the abscissa; about 1.2 % of the draws fall
    outside the layer's core and take more words (wedge test, Marsaglia's tail beyond
    `ZIGGURAT_R`, or a new draw). The words are read in order, so the normals depend on the
    generator's stream alone. Measured on the reference machine: 1.8 ms for 409 600 normals
    against 3.9 ms for ``rng.standard_normal(dtype=np.float32)``. The generator is advanced by
    more outputs than the normals use, so give the noise its own stream.
    """
    if size < 0:
        raise ValueError(f"size must be >= 0, got {size}")
    out = np.empty(size, dtype=dtype)
    if size:
        _modulated_noise(rng, out, np.array([0, size]), np.ones(1, dtype=dtype))
    return out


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
    noise_rng: np.random.Generator | None = None,
    normals: Literal["ziggurat", "numpy"] = "ziggurat",
    envelope_m: float = 0.0,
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
        Source of the section ratios, and of the white noise too unless ``noise_rng`` is given
        (see Notes for the order).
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
    noise_rng : numpy.random.Generator, optional
        Separate source of the white noise (the campaign gives the ratios and the noise child
        streams of their own, so that either can change without moving the other).
    normals : {"ziggurat", "numpy"}
        Normal generator of the white noise: `standard_normals` (default), or
        ``rng.standard_normal(M, dtype)`` in the FFT's dtype, the generator of release edd8a49
        and of schema-1 campaigns, kept so that their roads can still be rebuilt exactly.
    envelope_m : float
        Tyre contact length ``l``, m (finite, >= 0). When > 0 the profile is the *effective* road
        under a tyre of that footprint: the amplitude of step 3 is multiplied by
        `envelope_response` ``H(n_k) = sinc²(n_k l / 2)`` (a triangular average over ``l``),
        applied exactly on the FFT grid and hence circular over the ``M`` samples like the road
        filter itself. The random draws are unchanged, so the same generator state gives the
        point-contact road filtered. 0 (default) is a point contact and leaves every number
        bit-identical to a generator without the filter. Do not apply it to a road estimated
        from a vehicle's responses, which is already that vehicle's effective road
        (``docs/tyre_envelope.md``).

    Returns
    -------
    RoadProfile
        Heights (read-only, of ``dtype``, shape (n,)) and the ratios of the sections that overlap
        them.

    Raises
    ------
    ValueError
        On a non-finite or non-positive ``s0``, ``theta``, ``length_m``, ``spatial_step_m`` or
        ``section_length_m``, a band outside (0, Nyquist], a profile too short for the band, or a
        negative or non-finite ``envelope_m``.

    Notes
    -----
    With ``n`` samples and ``M = fft_length(n)``:

    1. ``r = rng.gamma(θ, 1/θ, J)`` for the ``J`` sections that cover the ``M`` samples (skipped
       when stationary). The ratios are *not* renormalised, so ``E[r_j] = 1`` holds over the
       ensemble, not within each profile.
    2. ``w = standard_normals(noise_rng or rng, M)``: float32 normals of the ziggurat of
       `standard_normals` (the same values for both precisions), each multiplied by
       ``sqrt(S0 · r_j)`` (sample i in section j) in the precision of the FFT as it is drawn.
    3. ``h = IRFFT(|H(n_k)| · RFFT(w))`` with ``|H(n_k)| = sqrt(Gd(n_k; S0=1) / (2Δx))`` for
       ``n_k = k / (MΔx)`` inside the band and 0 outside, times ``envelope_response(n_k, l)``
       when ``envelope_m = l > 0``; the first ``n`` samples are kept.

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
    envelope_m = _check_envelope(envelope_m)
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
    # The noise is drawn, scaled section by section and written in the FFT's precision in one
    # pass into a reused buffer (no page faults, no separate scaling pass).
    work = _SCRATCH.buffer(n_fft, np.float32 if single else np.float64)
    scale = np.sqrt(s0 * ratios).astype(work.dtype)
    source = rng if noise_rng is None else noise_rng
    if normals == "ziggurat":
        _modulated_noise(source, work, bounds, scale)
    elif normals == "numpy":
        source.standard_normal(dtype=work.dtype.type, out=work)
        np.multiply(work, np.repeat(scale, np.diff(bounds)), out=work)
    else:
        raise ValueError(f"normals must be 'ziggurat' or 'numpy', got {normals!r}")

    if envelope_m > 0.0:
        amplitude = _unit_amplitude(
            n_fft, spatial_step_m, (lo, hi), float(waviness), single, envelope_m
        )
    else:
        # The very call (and cache entry) of a point contact: bit-identical, no multiply.
        amplitude = _unit_amplitude(n_fft, spatial_step_m, (lo, hi), float(waviness), single)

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
