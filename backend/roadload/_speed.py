"""Speed model: one vector of 15 correlated mean speeds per simulated customer (METHOD.md §5)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

MAX_REDRAWS = 10_000
"""Speed vectors drawn before giving up on a truncation that almost never accepts."""


class SpeedModelError(ValueError):
    """The speed truncation rejects (almost) every draw."""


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
        Marginal mean and standard deviation of each component, km/h.
    correlation : float
        ρ between every pair of components, in [0, 1].
    speed_min_kmh : float
        A vector with any component below it is redrawn whole, km/h.
    rng : numpy.random.Generator
        Source of the draws (consumed: 1 + k normals per attempt).

    Returns
    -------
    numpy.ndarray, shape (k,)
        Speeds, km/h.

    Raises
    ------
    SpeedModelError
        When `MAX_REDRAWS` attempts all had a component below ``speed_min_kmh``.

    Notes
    -----
    An equicorrelated normal vector is drawn with one common factor,
    ``z_i = sqrt(ρ)·z₀ + sqrt(1 − ρ)·ε_i``, which is exact for every ρ in [0, 1] (ρ = 1 included,
    where a Cholesky factor of the correlation matrix would not exist).
    """
    mean = np.asarray(mean_kmh, dtype=np.float64)
    std = np.asarray(std_kmh, dtype=np.float64)
    if mean.shape != std.shape or mean.ndim != 1:
        raise ValueError("mean_kmh and std_kmh must be 1-D arrays of the same length")
    if not 0.0 <= correlation <= 1.0:
        raise ValueError(f"speed correlation must be in [0, 1], got {correlation}")
    a, b = math.sqrt(correlation), math.sqrt(1.0 - correlation)
    for _ in range(MAX_REDRAWS):
        z0 = rng.standard_normal()
        eps = rng.standard_normal(mean.size)
        speeds = mean + std * (a * z0 + b * eps)
        if np.all(speeds >= speed_min_kmh):
            return speeds
    raise SpeedModelError(
        f"no speed vector with every component >= {speed_min_kmh} km/h in {MAX_REDRAWS} draws; "
        "check the speed means and speed_min_kmh"
    )
