"""Repetitions of proving-ground events that reproduce a damage target on every criterion at once.

A schedule is a non-negative number of laps r_e of each event e. Lap e adds ``A[e, k]`` to
quantity k (a criterion at one Basquin slope), so the schedule achieves ``a = Aᵀ r``. Matching a
target T on every k at once is generally impossible with few events; what durability engineers
want is the same damage *ratio* everywhere, so the mismatch is measured in log damage::

    minimise  Σ_k w_k · (log a_k − log T_k)²   over r ≥ 0,

weighted by w_k (default 1: every criterion and slope counts alike). A ratio of 2 too much
weighs as much as a ratio of 2 too little, whatever the units ((m/s²)^β, N^β) or β.

The solution is found in two steps: a linear non-negative least-squares start on the rows
scaled by 1/T_k (the relative error, which the log error equals to first order), then a
bounded trust-region refinement of the log residuals (`scipy.optimize.least_squares`). The
continuous laps are finally made whole: rounded to the nearest lap, then improved one lap at a
time (±1 on one event) while the log error falls — a proving ground runs whole laps.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares, nnls

FloatArray = npt.NDArray[np.float64]

MAX_WHOLE_LAP_STEPS = 10_000
"""Most single-lap moves of the whole-lap improvement (each must lower the error)."""


class ScheduleError(ValueError):
    """A schedule's target or events cannot be matched (the message says why)."""


def _check(
    target: npt.ArrayLike, per_lap: npt.ArrayLike, weights: npt.ArrayLike | None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    t = np.asarray(target, dtype=np.float64)
    a = np.asarray(per_lap, dtype=np.float64)
    if t.ndim != 1 or t.size == 0:
        raise ScheduleError("the target must be a non-empty vector")
    if a.ndim != 2 or a.shape[1] != t.size or a.shape[0] == 0:
        raise ScheduleError(
            f"per-lap damage must have one row per event and {t.size} columns, got {a.shape}"
        )
    if not (np.all(np.isfinite(t)) and np.all(t > 0)):
        raise ScheduleError("every target damage must be a positive finite number")
    if not (np.all(np.isfinite(a)) and np.all(a >= 0)):
        raise ScheduleError("every per-lap damage must be a non-negative finite number")
    uncovered = np.flatnonzero(a.sum(axis=0) == 0)
    if uncovered.size:
        raise ScheduleError(
            f"no event causes any damage in quantity {int(uncovered[0])}: it cannot be matched"
        )
    w = np.ones(t.size) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != t.shape or not (np.all(np.isfinite(w)) and np.all(w >= 0)) or not w.any():
        raise ScheduleError("weights must be non-negative, finite, not all 0, one per quantity")
    return t, a, w


def log_error(
    repetitions: npt.ArrayLike,
    target: npt.ArrayLike,
    per_lap: npt.ArrayLike,
    weights: npt.ArrayLike | None = None,
) -> float:
    """Return ``Σ_k w_k (log a_k − log T_k)²`` of a schedule (∞ when some a_k is 0).

    Parameters
    ----------
    repetitions : array_like, shape (E,)
        Laps of each event (>= 0).
    target : array_like, shape (K,)
        Target damage of each quantity (> 0).
    per_lap : array_like, shape (E, K)
        Damage of one lap of each event in each quantity (>= 0), in the target's units.
    weights : array_like, shape (K,), optional
        w_k (default: 1 each).
    """
    t, a, w = _check(target, per_lap, weights)
    achieved = np.asarray(repetitions, dtype=np.float64) @ a
    if np.any(achieved <= 0):
        return math.inf
    return float(np.sum(w * (np.log(achieved) - np.log(t)) ** 2))


def solve_repetitions(
    target: npt.ArrayLike,
    per_lap: npt.ArrayLike,
    weights: npt.ArrayLike | None = None,
) -> FloatArray:
    """Return the continuous non-negative laps that best match the target in log damage.

    Parameters
    ----------
    target : array_like, shape (K,)
        Target damage of each quantity (criterion × slope), > 0.
    per_lap : array_like, shape (E, K)
        Damage of one lap of each event, >= 0; every quantity must be reached by some event.
    weights : array_like, shape (K,), optional
        Weight of each quantity's squared log error (default 1 each).

    Returns
    -------
    numpy.ndarray, shape (E,)
        r ≥ 0 minimising ``Σ_k w_k (log (Aᵀr)_k − log T_k)²`` (a local minimum from the linear
        start; the problem is convex in the log-sum-exp sense along rays, and in practice the
        start is already near).

    Raises
    ------
    ScheduleError
        For malformed inputs or a quantity no event reaches.
    """
    t, a, w = _check(target, per_lap, weights)
    sw = np.sqrt(w)
    # Linear start: relative errors (Aᵀr − T)/T, which equal the log errors to first order.
    scaled = (a / t).T * sw[:, None]
    r0, _ = nnls(scaled, sw.copy())
    if not np.any(r0 > 0):
        r0 = np.full(a.shape[0], 1.0 / a.shape[0]) / np.max(a / t)
    # A quantity at 0 has an infinite log error: lift every lap a little for the refinement.
    r0 = np.maximum(r0, 1e-9 * max(float(r0.max()), 1e-300))
    log_t = np.log(t)

    def residual(r: FloatArray) -> FloatArray:
        achieved = np.maximum(r @ a, 1e-300)
        return np.asarray(sw * (np.log(achieved) - log_t), dtype=np.float64)

    def jacobian(r: FloatArray) -> FloatArray:
        achieved = np.maximum(r @ a, 1e-300)
        return np.asarray((a / achieved).T * sw[:, None], dtype=np.float64)

    fit = least_squares(
        residual,
        r0,
        jac=jacobian,
        bounds=(0.0, np.inf),
        method="trf",
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-12,
        x_scale="jac",
    )
    r = np.maximum(np.asarray(fit.x, dtype=np.float64), 0.0)
    start_error = float(np.sum(residual(r0) ** 2))
    return r if float(np.sum(residual(r) ** 2)) <= start_error else r0


def whole_laps(
    repetitions: npt.ArrayLike,
    target: npt.ArrayLike,
    per_lap: npt.ArrayLike,
    weights: npt.ArrayLike | None = None,
) -> npt.NDArray[np.int64]:
    """Round continuous laps to whole ones, then move single laps while the log error falls.

    Parameters
    ----------
    repetitions : array_like, shape (E,)
        Continuous laps (`solve_repetitions`).
    target, per_lap, weights
        As for `solve_repetitions`.

    Returns
    -------
    numpy.ndarray of int64, shape (E,)
        Whole laps ≥ 0 whose log error is at most that of the rounded laps (and not infinite
        unless every rounding leaves a quantity at 0).
    """
    t, a, w = _check(target, per_lap, weights)
    laps = np.rint(np.maximum(np.asarray(repetitions, dtype=np.float64), 0.0)).astype(np.int64)
    # A quantity left at 0 by the rounding (a tiny event rounded away) gets one lap of its
    # largest contributor, so that the error is finite and the moves below can compare.
    for k in np.flatnonzero(laps @ a <= 0):
        laps[int(np.argmax(a[:, k]))] += 1
    best = log_error(laps, t, a, w)
    for _ in range(MAX_WHOLE_LAP_STEPS):
        move, gain = None, 0.0
        for e in range(a.shape[0]):
            for step in (1, -1):
                if laps[e] + step < 0:
                    continue
                laps[e] += step
                error = log_error(laps, t, a, w)
                laps[e] -= step
                if best - error > gain:
                    move, gain = (e, step), best - error
        if move is None:
            break
        laps[move[0]] += move[1]
        best -= gain
    return laps
