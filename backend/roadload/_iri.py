"""International Roughness Index (IRI) of a longitudinal profile: the Golden Car at 80 km/h.

The IRI is the average rectified suspension velocity of a reference quarter car (the "Golden Car")
driven over the profile at 80 km/h, divided by the speed: a slope, reported in m/km (= mm/m).
Procedure as in ASTM E1926 / Sayers' World Bank papers: 250 mm moving-average smoothing of the
profile, 11 m initialisation, per-unit-sprung-mass parameters below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Final

import numpy as np
import numpy.typing as npt
import scipy.linalg

from roadload._jit import njit

__all__ = [
    "GOLDEN_CAR",
    "IRI_SPEED_M_PER_S",
    "IriResult",
    "golden_car_matrices",
    "iri",
]

FloatArray = npt.NDArray[np.float64]

GOLDEN_CAR: Final[dict[str, float]] = {
    "k1": 653.0,  # tyre stiffness / sprung mass, 1/s²
    "k2": 63.3,  # suspension stiffness / sprung mass, 1/s²
    "mu": 0.15,  # unsprung mass / sprung mass
    "c": 6.0,  # suspension damping / sprung mass, 1/s
}
"""Golden Car parameters per unit sprung mass (ASTM E1926)."""

IRI_SPEED_M_PER_S: Final[float] = 80.0 / 3.6
"""Simulated speed of the IRI, 80 km/h in m/s."""

SMOOTHING_BASE_M: Final[float] = 0.25
"""Base length of the moving average applied to the profile, m."""

INITIALISATION_M: Final[float] = 11.0
"""Distance over which the initial slope is taken, m."""


@dataclass(frozen=True)
class IriResult:
    """IRI of a profile, overall and per segment.

    Attributes
    ----------
    overall_m_per_km : float
        IRI of the whole profile, m/km.
    segment_m_per_km : numpy.ndarray of float64
        IRI of each complete segment of ``segment_length_m``, m/km, shape (n_segments,);
        empty when no segment length was asked for.
    segment_length_m : float or None
        The segment length used, m.
    """

    overall_m_per_km: float
    segment_m_per_km: FloatArray
    segment_length_m: float | None


def golden_car_matrices(
    spatial_step_m: float, speed_m_per_s: float = IRI_SPEED_M_PER_S
) -> tuple[FloatArray, FloatArray]:
    """Exact discrete-time Golden Car driven by a profile slope held constant over each step.

    Parameters
    ----------
    spatial_step_m : float
        Distance travelled per step Δx, m.
    speed_m_per_s : float
        Speed v, m/s.

    Returns
    -------
    ad : numpy.ndarray of float64, shape (4, 4)
        State transition over one step.
    bd : numpy.ndarray of float64, shape (4,)
        Response of the state to a unit slope input over one step.

    Notes
    -----
    State ``p = [(zs − y)/v, żs/v, (zu − y)/v, żu/v]`` (displacements relative to the road,
    velocities as slopes), input the road slope ``s = dy/dx = ẏ/v``:

    ``ṗ = A p + B s``, ``A = [[0, 1, 0, 0], [−k2, −c, k2, c], [0, 0, 0, 1],
    [k2/μ, c/μ, −(k1 + k2)/μ, −c/μ]]``, ``B = [−1, 0, −1, 0]ᵀ``.

    A profile that is linear between its samples has a constant slope over each step, so the
    zero-order hold on the *slope* (a first-order hold on the elevation) is exact:
    ``[[Ad, Bd], [0, 1]] = expm([[A, B], [0, 0]] · Δx / v)``. Relative coordinates make the
    state independent of the absolute elevation, which keeps the recursion well conditioned.
    """
    k1, k2, mu, c = (GOLDEN_CAR[key] for key in ("k1", "k2", "mu", "c"))
    a = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-k2, -c, k2, c],
            [0.0, 0.0, 0.0, 1.0],
            [k2 / mu, c / mu, -(k1 + k2) / mu, -c / mu],
        ]
    )
    block = np.zeros((5, 5))
    block[:4, :4] = a
    block[[0, 2], 4] = -1.0
    dt = spatial_step_m / speed_m_per_s
    exp_block = scipy.linalg.expm(block * dt)
    ad = np.ascontiguousarray(exp_block[:4, :4])
    bd = np.ascontiguousarray(exp_block[:4, 4])
    return ad, bd


@lru_cache(maxsize=8)
def _cached_matrices(spatial_step_m: float) -> tuple[FloatArray, FloatArray]:
    ad, bd = golden_car_matrices(spatial_step_m)
    ad.flags.writeable = False
    bd.flags.writeable = False
    return ad, bd


@njit
def _rectified_slope(
    slopes: FloatArray, ad: FloatArray, bd: FloatArray, initial_slope: float
) -> FloatArray:  # pragma: no cover - compiled
    """Run the discrete Golden Car; return |żs − żu| / v after each step (m/m), shape (m,)."""
    p0 = 0.0
    p1 = initial_slope
    p2 = 0.0
    p3 = initial_slope
    out = np.empty(slopes.size)
    for i in range(slopes.size):
        s = slopes[i]
        q0 = ad[0, 0] * p0 + ad[0, 1] * p1 + ad[0, 2] * p2 + ad[0, 3] * p3 + bd[0] * s
        q1 = ad[1, 0] * p0 + ad[1, 1] * p1 + ad[1, 2] * p2 + ad[1, 3] * p3 + bd[1] * s
        q2 = ad[2, 0] * p0 + ad[2, 1] * p1 + ad[2, 2] * p2 + ad[2, 3] * p3 + bd[2] * s
        q3 = ad[3, 0] * p0 + ad[3, 1] * p1 + ad[3, 2] * p2 + ad[3, 3] * p3 + bd[3] * s
        p0, p1, p2, p3 = q0, q1, q2, q3
        out[i] = abs(p1 - p3)
    return out


def iri(
    heights: npt.ArrayLike, spatial_step_m: float, *, segment_length_m: float | None = None
) -> IriResult:
    """Compute the International Roughness Index of a profile.

    Parameters
    ----------
    heights : array_like of float, shape (n,)
        Profile elevation, m, sampled every ``spatial_step_m``.
    spatial_step_m : float
        Sampling step Δx, m.
    segment_length_m : float, optional
        If given, also return the IRI of each complete segment of this length, m.

    Returns
    -------
    IriResult
        Overall and per-segment IRI, m/km.

    Raises
    ------
    ValueError
        On non-finite heights, a non-positive step, a profile not longer than the 11 m
        initialisation plus the smoothing base, or a segment length outside [Δx, profile length].

    Notes
    -----
    1. Smoothing: a moving average over ``k = max(1, round(0.25 m / Δx))`` samples; the slope of
       the smoothed, linearly interpolated profile over step i is ``s_i = (h[i+k] − h[i]) / (kΔx)``,
       i = 0 … n − k − 1.
    2. Initialisation: ``żs/v = żu/v = (h[a] − h[0]) / (aΔx)`` with ``a = round(11 m / Δx)``,
       body and wheel on the road (relative displacements 0).
    3. The Golden Car (`golden_car_matrices`) is stepped exactly over each ``s_i``;
       ``IRI = 1000 · mean_i |żs − żu| / v`` in m/km over every step of the profile. Segment
       values average the steps that start inside each segment (a segment of samples
       ``[jS, (j+1)S)``, S = round(segment_length_m / Δx)); only complete segments are reported,
       the last one ends k steps early because of the smoothing.
    """
    dx = float(spatial_step_m)
    if not math.isfinite(dx) or dx <= 0.0:
        raise ValueError(f"spatial_step_m must be a finite positive number, got {spatial_step_m!r}")
    h = np.ascontiguousarray(heights, dtype=np.float64)
    if h.ndim != 1:
        raise ValueError(f"heights must be 1-D, got shape {h.shape}")
    if not np.all(np.isfinite(h)):
        raise ValueError("heights must be finite (no NaN or inf)")
    k = max(1, round(SMOOTHING_BASE_M / dx))
    a = max(1, round(INITIALISATION_M / dx))
    if h.size <= max(a, k) + 1:
        raise ValueError(
            f"profile too short for the IRI: {h.size} samples of {dx} m; it must be longer than "
            f"the {INITIALISATION_M:g} m initialisation"
        )
    slopes = (h[k:] - h[:-k]) / (k * dx)
    initial_slope = float(h[a] - h[0]) / (a * dx)
    ad, bd = _cached_matrices(dx)
    rectified = _rectified_slope(slopes, ad, bd, initial_slope)
    overall = 1000.0 * float(np.mean(rectified))

    if segment_length_m is None:
        return IriResult(overall, np.empty(0), None)
    seg = float(segment_length_m)
    if not math.isfinite(seg) or seg < dx or seg > h.size * dx * (1.0 + 1e-12):
        raise ValueError(
            f"segment_length_m must lie between spatial_step_m and the profile length "
            f"({h.size * dx:g} m), got {segment_length_m!r}"
        )
    per_segment = round(seg / dx)
    if per_segment <= k:
        raise ValueError(
            f"segment_length_m={seg} must be longer than the {SMOOTHING_BASE_M} m smoothing base"
        )
    n_segments = h.size // per_segment
    starts = np.arange(n_segments) * per_segment
    ends = np.minimum(starts + per_segment, rectified.size)
    cumulative = np.concatenate(([0.0], np.cumsum(rectified)))
    segment = 1000.0 * (cumulative[ends] - cumulative[starts]) / (ends - starts)
    return IriResult(overall, segment, seg)
