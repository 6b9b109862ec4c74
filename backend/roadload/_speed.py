"""Speed model: one vector of 15 correlated mean speeds per simulated customer (METHOD.md §5).

Each component is normal N(μ_j, σ_j²) truncated below at ``speed_min_kmh``, and the components
are tied by a Gaussian copula with the equicorrelated matrix of parameter ρ: an equicorrelated
standard normal vector z is drawn (one common factor), and each component is mapped through its
own truncated-normal marginal by inversion, ``v_j = F_j⁻¹(Φ(z_j))``.

This replaces the truncated multivariate normal of the previous release (redraw the whole vector
until every component is above the bound). Why: the redraw consumed a random number of draws, so
a change to one situation's truncation (or mean) moved the speeds of every other situation and of
every later attempt; the copula uses exactly 1 + 15 normals whatever the bounds, each component's
marginal is exactly its truncated normal, and a component depends only on its own parameters and
on z. Nothing can fail to accept: a bound far in a tail is still drawn to full precision
(`roadload._truncated`). When the truncation removes little mass (the reference regions: about
1e-5 of each marginal) the two models agree to that order: from the same normals the speeds are
those of the previous release within ~1e-5 relative; they differ only when the bound cuts deep,
where the copula keeps the marginals and ρ's rank dependence rather than the joint conditioning.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy import special

from roadload._truncated import truncated_normal_inverse


class SpeedModelError(ValueError):
    """The speed model cannot be drawn (a zero standard deviation with a mean below the bound)."""


def draw_speeds(
    mean_kmh: npt.ArrayLike,
    std_kmh: npt.ArrayLike,
    correlation: float,
    speed_min_kmh: float,
    rng: np.random.Generator,
) -> npt.NDArray[np.float64]:
    """Draw one customer's mean speed in each situation.

    Parameters
    ----------
    mean_kmh, std_kmh : array_like, shape (k,)
        Mean and standard deviation of each component before truncation, km/h.
    correlation : float
        ρ of the Gaussian copula between every pair of components, in [0, 1].
    speed_min_kmh : float
        Lower truncation bound of every component, km/h.
    rng : numpy.random.Generator
        Source of the draws (consumed: exactly 1 + k standard normals, z₀ then ε).

    Returns
    -------
    numpy.ndarray, shape (k,)
        Speeds, km/h, each ``>= speed_min_kmh``.

    Raises
    ------
    SpeedModelError
        When a component has a zero standard deviation and a mean below ``speed_min_kmh``.

    Notes
    -----
    ``z_j = sqrt(ρ)·z₀ + sqrt(1 − ρ)·ε_j`` is exact for every ρ in [0, 1] (ρ = 1 included, where a
    Cholesky factor would not exist); then ``v_j = F_j⁻¹(Φ(z_j))`` with ``F_j`` the normal
    ``N(μ_j, σ_j²)`` truncated below at ``speed_min_kmh``, evaluated from the upper tail
    ``log Q(z_j)`` so that neither tail loses precision. A component with σ_j = 0 is μ_j.
    """
    mean = np.asarray(mean_kmh, dtype=np.float64)
    std = np.asarray(std_kmh, dtype=np.float64)
    if mean.shape != std.shape or mean.ndim != 1:
        raise ValueError("mean_kmh and std_kmh must be 1-D arrays of the same length")
    if not 0.0 <= correlation <= 1.0:
        raise ValueError(f"speed correlation must be in [0, 1], got {correlation}")
    if np.any(std < 0.0) or not np.all(np.isfinite(std)) or not np.all(np.isfinite(mean)):
        raise ValueError("speed means must be finite and standard deviations finite and >= 0")
    degenerate = std == 0.0
    if np.any(degenerate & (mean < speed_min_kmh)):
        raise SpeedModelError(
            f"a speed with zero standard deviation lies below speed_min_kmh={speed_min_kmh} km/h"
        )
    a, b = math.sqrt(correlation), math.sqrt(1.0 - correlation)
    z0 = rng.standard_normal()
    eps = rng.standard_normal(mean.size)
    z = a * z0 + b * eps
    safe_std = np.where(degenerate, 1.0, std)
    speeds = truncated_normal_inverse(
        mean, safe_std, speed_min_kmh, special.ndtr(z), special.log_ndtr(-z)
    )
    out: npt.NDArray[np.float64] = np.where(degenerate, mean, speeds)
    return out


MAX_REDRAWS_V1 = 10_000
"""Speed vectors `draw_speeds_v1` draws before giving up."""


def draw_speeds_v1(
    mean_kmh: npt.ArrayLike,
    std_kmh: npt.ArrayLike,
    correlation: float,
    speed_min_kmh: float,
    rng: np.random.Generator,
) -> npt.NDArray[np.float64]:
    """Draw the speeds as release edd8a49 did (schema-1 campaigns): truncated multivariate normal.

    The whole vector ``mean + std · (sqrt(ρ) z₀ + sqrt(1 − ρ) ε)`` is redrawn (1 + k normals per
    attempt) until every component is ``>= speed_min_kmh``. Kept only so that the roads of stored
    schema-1 campaigns can be rebuilt exactly; new campaigns use `draw_speeds`.

    Raises
    ------
    SpeedModelError
        After `MAX_REDRAWS_V1` attempts with a component below the bound.
    """
    mean = np.asarray(mean_kmh, dtype=np.float64)
    std = np.asarray(std_kmh, dtype=np.float64)
    a, b = math.sqrt(correlation), math.sqrt(1.0 - correlation)
    for _ in range(MAX_REDRAWS_V1):
        z0 = rng.standard_normal()
        eps = rng.standard_normal(mean.size)
        speeds: npt.NDArray[np.float64] = mean + std * (a * z0 + b * eps)
        if np.all(speeds >= speed_min_kmh):
            return speeds
    raise SpeedModelError(
        f"no speed vector with every component >= {speed_min_kmh} km/h in {MAX_REDRAWS_V1} "
        "draws; check the speed means and speed_min_kmh"
    )
