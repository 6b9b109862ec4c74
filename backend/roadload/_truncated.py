"""Normal distribution truncated below, drawn by inversion (one uniform or one normal a draw).

``X ~ N(μ, σ²)`` conditioned on ``X ≥ a`` has the CDF ``F_T(x) = (F(x) − F(a)) / (1 − F(a))``, so
``x = F⁻¹(F(a) + p · (1 − F(a)))`` for ``p ~ U(0, 1)``. Written naively this fails in the far tail:
for ``α = (a − μ)/σ`` beyond ~8, ``F(a)`` rounds to 1 and every draw lands on ``a`` or on ∞. The
functions here work with the *upper-tail* probability instead, in logarithms:
``1 − F(x) = (1 − p) · Q(α)`` with ``Q(α) = 1 − Φ(α)``, i.e.
``log Q(z) = log(1 − p) + log Q(α)``, which `scipy.special.log_ndtr` and `scipy.special.ndtri_exp`
evaluate without underflow for any α (a truncation at α = 400 is still drawn to full precision).
When that upper-tail probability exceeds 1/2 (the draw lies below the median of the untruncated
normal) the lower-tail form ``Φ(z) = Φ(α) + p · Q(α)`` is used: a sum of two non-negative terms,
so no cancellation either.

No rejection loop: the number of random numbers a draw consumes is fixed (one), so changing a
truncation bound changes that draw alone and never shifts the draws that follow.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy import special

__all__ = ["open_uniform", "truncated_normal_inverse"]

FloatArray = npt.NDArray[np.float64]

_LOG_HALF = math.log(0.5)


def open_uniform(rng: np.random.Generator) -> float:
    """Return one uniform on the open interval (0, 1) from one 64-bit output of ``rng``.

    ``u = (⌊b / 2^12⌋ + ½) · 2^-52`` for the raw output b: 2^52 equally likely values, each the
    midpoint of its cell, never 0 or 1 (so a draw truncated at a strict bound never sits on it,
    and ``log(1 − u)`` is always finite).
    """
    b = int(rng.bit_generator.random_raw())
    return ((b >> 12) + 0.5) * 2.0**-52


def truncated_normal_inverse(
    mean: npt.ArrayLike,
    std: npt.ArrayLike,
    lower: npt.ArrayLike,
    p: npt.ArrayLike,
    log_q: npt.ArrayLike,
) -> FloatArray:
    """Return the ``p``-quantile of ``N(mean, std²)`` truncated below at ``lower``.

    Parameters
    ----------
    mean, std, lower : array_like
        Mean, standard deviation (> 0) and lower bound of the untruncated normal, in the unit of
        the quantity (broadcast together).
    p : array_like
        Probability level in (0, 1).
    log_q : array_like
        ``log(1 − p)``, given separately so that a level near 1 keeps its precision (pass
        ``log1p(−u)`` for a uniform u, ``log_ndtr(−z)`` for the level ``Φ(z)`` of a normal z).

    Returns
    -------
    numpy.ndarray of float64
        The quantiles, ``≥ lower`` (a result that rounds below the bound is set to it).

    Notes
    -----
    See the module docstring. ``z = −ndtri_exp(log_q + log Q(α))`` when that upper-tail log
    probability is below log ½, else ``z = ndtri(Φ(α) + p · Q(α))``; then ``x = μ + σ z``.
    """
    mu = np.asarray(mean, dtype=np.float64)
    sd = np.asarray(std, dtype=np.float64)
    a = np.asarray(lower, dtype=np.float64)
    pp = np.asarray(p, dtype=np.float64)
    lq = np.asarray(log_q, dtype=np.float64)
    alpha = (a - mu) / sd
    log_keep = special.log_ndtr(-alpha)  # log Q(α), finite for any finite α
    log_upper = lq + log_keep
    upper = log_upper < _LOG_HALF
    # Evaluate each branch only where it is used (and with harmless arguments elsewhere).
    z_up = -special.ndtri_exp(np.where(upper, log_upper, _LOG_HALF - 1.0))
    lower_level = special.ndtr(alpha) + pp * np.exp(log_keep)
    z_lo = special.ndtri(np.where(upper, 0.25, lower_level))
    z = np.where(upper, z_up, z_lo)
    out: FloatArray = np.maximum(mu + sd * z, a)
    return out
