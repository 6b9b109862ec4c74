"""Rainflow counting (ASTM E1049-85 §5.4.4) and the pseudo-damage criterion.

The pseudo-damage of a response signal (METHOD.md §6) is ``d = Σ nᵢ · Δᵢ^β`` over its rainflow
cycles, ``Δᵢ`` the cycle *range* in the signal's unit (m/s² for accelerations), ``nᵢ = 1`` for a
closed cycle and ``0.5`` for a half cycle. It is the campaign's hot path (two signals of 400 000
samples per simulated profile), so counting runs in compiled kernels, never in per-sample Python.

The module follows pyLife's split of rainflow counting into

* **detection** — which cycles the signal contains: the turning-point filter (``_detect``) and the
  three-point stack of ASTM E1049-85 §5.4.4 (``_stack_feed``, ``_finish``);
* **recording** — what is done with each detected cycle: add its pseudo-damage (the hot path,
  nothing stored) or store its range, mean and count (:func:`rainflow_cycles`, matrices, the
  streaming counter). The recorder is a flag that is constant for a whole run, so its branch is
  always predicted and costs nothing.

Detection is chunkable. Between chunks it carries only the previous sample, the pending
turning-point candidate, the last non-zero slope and the residue stack, so
:class:`RainflowCounter` fed a signal in any number of chunks gives exactly (bit for bit) the
result of counting the whole signal at once.

The reference behaviour is the ``rainflow`` package (3.2): same reversal rule, same stack rule, same
ties, same cycle order. The one deliberate difference is the two-sample signal, which that package
does not count at all (see :func:`turning_points`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from roadload._jit import njit

__all__ = [
    "Cycles",
    "OutsidePolicy",
    "RainflowCounter",
    "cycles_matrix",
    "pseudo_damage",
    "rainflow_cycles",
    "rainflow_matrix",
    "turning_points",
]

FloatArray = npt.NDArray[np.float64]

OutsidePolicy = Literal["raise", "drop"]
"""What a rainflow matrix does with cycles outside its edges: raise ``ValueError`` or drop them."""

_MAX_FAST_POWER = 64.0
"""Integer and half-integer β up to this use repeated squaring (and one sqrt), not libm ``pow``."""

_BLOCK = 2048
"""Samples per detection block: the block's turning points stay in L1 cache for the stack step."""

# Recorders (see the module docstring).
_REC_DAMAGE = 0  # add count · range**beta to a running sum, store nothing
_REC_CYCLES = 1  # store range, mean and count of every cycle


# ------------------------------------------------------------------------------------------------
# Compiled kernels
# ------------------------------------------------------------------------------------------------


@njit
def _power(r: float, code: int, beta: float) -> float:
    """Return ``r**beta``, ``code`` being ``2·beta`` if that is a small integer, else -1.

    Exponentiation by squaring, plus one ``sqrt`` for half-integer β, is several times cheaper
    than libm ``pow`` and differs from it by a few ulp, far below what the criterion needs.
    """
    if code < 0:
        return float(r**beta)
    if code == 12:
        # β = 6, the default: the squaring loop below computes exactly this product, unrolled.
        r2 = r * r
        return r2 * r2 * r2
    acc = 1.0
    base = r
    n = code >> 1
    while n > 0:
        if n & 1:
            acc *= base
        base *= base
        n >>= 1
    if code & 1:
        acc *= math.sqrt(r)
    return acc


@njit
def _detect(
    x: FloatArray,
    start: int,
    stop: int,
    prev: float,
    cand: float,
    d_last: float,
    out: FloatArray,
) -> tuple[int, float, float, float, bool]:
    """Write the turning points of ``x[start:stop]`` to ``out`` (detection, step 1).

    Parameters
    ----------
    x : ndarray of float64, shape (n,)
        Signal.
    start, stop : int
        Samples to scan.
    prev : float
        The sample before ``x[start]``.
    cand : float
        Pending candidate: the first sample of the latest run of equal values. It is a turning
        point when the slope after it has the opposite sign of the slope before it.
    d_last : float
        Latest non-zero slope, 0.0 while the signal has not moved yet.
    out : ndarray of float64, shape (≥ stop - start,)
        Receives the turning points found.

    Returns
    -------
    tuple
        ``(count, prev, cand, d_last, finite)``; ``finite`` is False if a sample was NaN or ±Inf.

    Notes
    -----
    The rule of ``rainflow.reversals``: a sample equal to the previous one is skipped (``d == 0``
    leaves the state alone, so a plateau yields its first sample, once); the candidate is a
    reversal when ``d_last · d < 0``. The product, not a sign test, is kept so that ties and
    underflow behave exactly as in the reference. The slope is taken from the previous *sample*
    (equal in value to the candidate) so that no long dependency chain runs through the loop, and
    the loop has no branch: the candidate is always written and the output index only advances
    on a reversal.
    """
    k = 0
    probe = 0.0  # stays 0.0 unless a sample is NaN/±Inf (v * 0.0 is NaN then): no branch needed
    for i in range(start, stop):
        v = x[i]
        probe += v * 0.0
        d = v - prev
        out[k] = cand
        k += 1 if d_last * d < 0.0 else 0
        moved = d != 0.0
        cand = v if moved else cand
        d_last = d if moved else d_last
        prev = v
    return k, prev, cand, d_last, probe == 0.0


@njit
def _stack_feed(
    points: FloatArray,
    npoints: int,
    stack: FloatArray,
    lo: int,
    hi: int,
    mode: int,
    code: int,
    beta: float,
    out_r: FloatArray,
    out_m: FloatArray,
    out_c: FloatArray,
    nout: int,
    damage: float,
) -> tuple[int, int, int, float]:
    """Push turning points on the residue stack, recording the cycles they close (step 2).

    Parameters
    ----------
    points : ndarray of float64
        Turning points; ``points[:npoints]`` are pushed in order.
    npoints : int
        Number of points to push.
    stack : ndarray of float64
        Residue stack ``stack[lo:hi]``, with room for ``hi + npoints`` entries.
    lo, hi : int
        Stack bounds.
    mode : int
        Recorder. ``_REC_DAMAGE`` adds ``count · range**beta`` to ``damage``; ``_REC_CYCLES``
        writes range, mean and count to ``out_r``, ``out_m``, ``out_c`` at ``nout``. A cycle
        removes at least one point, so they need room for ``hi - lo + npoints`` more cycles.
    code, beta :
        Exponent (see ``_power``).
    out_r, out_m, out_c : ndarray of float64
        Cycle outputs of ``_REC_CYCLES``; ignored (may be empty) for ``_REC_DAMAGE``.
    nout : int
        Cycles already in the outputs.
    damage : float
        Running pseudo-damage.

    Returns
    -------
    tuple
        ``(lo, hi, nout, damage)``.

    Notes
    -----
    ASTM E1049-85 §5.4.4, ``X`` the range of the two newest points, ``Y`` the range before it:
    ``X < Y`` → read the next point; ``Y`` holds the starting point (3 points on the stack) → half
    cycle ``Y``, discard the starting point, read the next point; else → full cycle ``Y``, discard
    its two points and compare again. ``X == Y`` closes ``Y``, as in the ``rainflow`` package.
    The stack is a deque (the starting point leaves at the bottom), so ``lo`` only increases.
    Range and mean are formed as the reference forms them (``|x₁ − x₂|``, ``0.5·(x₁ + x₂)``, ``x₁``
    the older point), so they match it bit for bit.
    """
    for j in range(npoints):
        point = points[j]
        stack[hi] = point
        hi += 1
        while hi - lo >= 3:
            x1 = stack[hi - 3]
            x2 = stack[hi - 2]
            big_y = abs(x2 - x1)
            if abs(point - x2) < big_y:
                break
            count = 0.5 if hi - lo == 3 else 1.0
            if mode == _REC_DAMAGE:
                damage += count * _power(big_y, code, beta)
            else:
                out_r[nout] = big_y
                out_m[nout] = 0.5 * (x1 + x2)
                out_c[nout] = count
                nout += 1
            if count == 0.5:
                lo += 1  # two points left: read the next one
                break
            hi -= 2
            stack[hi - 1] = point
    return lo, hi, nout, damage


@njit
def _reserve(stack: FloatArray, lo: int, hi: int, extra: int) -> tuple[FloatArray, int, int]:
    """Make room for ``extra`` pushes on ``stack[lo:hi]``: compact in place, or grow by doubling.

    Returns ``(stack, lo, hi)``, the stack possibly a new array.
    """
    if hi + extra <= stack.shape[0]:
        return stack, lo, hi
    size = hi - lo
    # A signal of growing amplitude drops its starting point again and again: lo creeps up while
    # the stack stays small, so compacting is usually enough.
    target = stack if 2 * (size + extra) <= stack.shape[0] else np.empty(2 * (size + extra))
    for k in range(size):  # moving down, so overlapping in place is safe
        target[k] = stack[lo + k]
    return target, 0, size


@njit
def _finish(
    stack: FloatArray,
    lo: int,
    hi: int,
    last: float,
    flush: bool,
    mode: int,
    code: int,
    beta: float,
    out_r: FloatArray,
    out_m: FloatArray,
    out_c: FloatArray,
    nout: int,
    damage: float,
) -> tuple[FloatArray, int, int, int, float]:
    """End the signal: push its last sample, then, if ``flush``, count the residue as half cycles.

    Modifies ``stack`` (pass a copy to keep counting afterwards); the outputs need room for
    ``hi - lo + 1`` cycles. Returns ``(stack, lo, hi, nout, damage)``.
    """
    stack, lo, hi = _reserve(stack, lo, hi, 1)
    last_point = np.empty(1)
    last_point[0] = last
    lo, hi, nout, damage = _stack_feed(
        last_point, 1, stack, lo, hi, mode, code, beta, out_r, out_m, out_c, nout, damage
    )
    if flush:
        for k in range(lo, hi - 1):
            rng = abs(stack[k] - stack[k + 1])
            if mode == _REC_DAMAGE:
                damage += 0.5 * _power(rng, code, beta)
            else:
                out_r[nout] = rng
                out_m[nout] = 0.5 * (stack[k] + stack[k + 1])
                out_c[nout] = 0.5
                nout += 1
    return stack, lo, hi, nout, damage


@njit
def _count(
    x: FloatArray,
    start: int,
    prev: float,
    cand: float,
    d_last: float,
    stack: FloatArray,
    lo: int,
    hi: int,
    mode: int,
    code: int,
    beta: float,
    out_r: FloatArray,
    out_m: FloatArray,
    out_c: FloatArray,
) -> tuple[FloatArray, int, int, float, float, float, int, float, bool]:
    """Count ``x[start:]`` block by block: detect turning points, then feed them to the stack.

    ``prev``, ``cand`` and ``d_last`` are the detector state (see ``_detect``), ``stack[lo:hi]``
    the residue; the outputs need room for ``hi - lo + len(x) - start`` cycles when recording.

    Returns
    -------
    tuple
        ``(stack, lo, hi, prev, cand, d_last, nout, damage, finite)``; the stack may be a new,
        larger array. If ``finite`` is False (a NaN or ±Inf), counting stopped half-way.

    Notes
    -----
    Detecting a block of turning points first, branch-free, and only then running the branchy
    stack over them is about 25 % faster than testing each sample and pushing at once: the
    reversal test of a random signal is unpredictable, a mispredicted branch costs ~20 cycles.
    """
    n = x.shape[0]
    buf = np.empty(_BLOCK)
    nout = 0
    damage = 0.0
    s = start
    while s < n:
        e = min(n, s + _BLOCK)
        k, prev, cand, d_last, finite = _detect(x, s, e, prev, cand, d_last, buf)
        if not finite:
            return stack, lo, hi, prev, cand, d_last, nout, damage, False
        stack, lo, hi = _reserve(stack, lo, hi, k)
        lo, hi, nout, damage = _stack_feed(
            buf, k, stack, lo, hi, mode, code, beta, out_r, out_m, out_c, nout, damage
        )
        s = e
    return stack, lo, hi, prev, cand, d_last, nout, damage, True


@njit
def _damage_whole(x: FloatArray, code: int, beta: float) -> tuple[float, bool]:
    """Return ``(pseudo-damage, finite)`` of a whole signal of at least 2 samples."""
    if not math.isfinite(x[0]):  # _detect probes the samples after the first one
        return 0.0, False
    none = np.empty(0)
    stack = np.empty(256)
    stack[0] = x[0]  # the first sample is always a turning point
    stack, lo, hi, _, _, _, _, damage, finite = _count(
        x, 1, x[0], x[0], 0.0, stack, 0, 1, _REC_DAMAGE, code, beta, none, none, none
    )
    if not finite:
        return 0.0, False
    _, _, _, _, damage = _finish(
        stack, lo, hi, x[-1], True, _REC_DAMAGE, code, beta, none, none, none, 0, damage
    )
    return damage, True


@njit
def _sum_damage(ranges: FloatArray, counts: FloatArray, code: int, beta: float) -> float:
    """Return ``Σ counts · ranges**beta``, summed in order with the terms of ``_stack_feed``."""
    damage = 0.0
    for k in range(ranges.shape[0]):
        damage += counts[k] * _power(ranges[k], code, beta)
    return damage


@njit
def _turning_points_kernel(x: FloatArray, out: FloatArray) -> tuple[int, bool]:
    """Write the turning points of ``x`` (≥ 2 samples) to ``out`` (size ≥ n + 1).

    Returns ``(count, finite)``.
    """
    n = x.shape[0]
    out[0] = x[0]
    k, _, _, _, finite = _detect(x, 1, n, x[0], x[0], 0.0, out[1:])
    out[k + 1] = x[n - 1]
    return k + 2, finite and math.isfinite(x[0])


# ------------------------------------------------------------------------------------------------
# Input checks
# ------------------------------------------------------------------------------------------------


def _as_signal(signal: npt.ArrayLike, name: str = "signal") -> FloatArray:
    """Return ``signal`` as a contiguous 1-D float64 array (no copy if it already is one)."""
    x = np.asarray(signal, dtype=np.float64)
    if x.ndim != 1:  # checked before ascontiguousarray, which turns a scalar into shape (1,)
        raise ValueError(f"{name} must be 1-D, got an array of shape {x.shape}")
    return np.ascontiguousarray(x)


def _raise_not_finite(x: FloatArray, name: str = "signal") -> None:
    """Raise the ``ValueError`` for a signal holding NaN or ±Inf (the slow path, errors only)."""
    bad = np.flatnonzero(~np.isfinite(x))
    raise ValueError(
        f"{name} holds {bad.size} non-finite value(s) (NaN or ±Inf), the first at index "
        f"{bad[0]} ({x[bad[0]]!r}); rainflow counting needs finite samples"
    )


def _exponent(beta: float) -> tuple[int, float]:
    """Validate ``beta`` and return ``(code, beta)`` for ``_power``.

    ``code = 2·beta`` when that is an integer and ``beta ≤ 64`` (squaring, plus one sqrt for
    half-integers), else ``-1`` (libm ``pow``).
    """
    b = float(beta)
    if not math.isfinite(b) or b < 0.0:
        raise ValueError(f"beta must be a finite number >= 0, got {beta!r}")
    two_b = 2.0 * b
    code = int(two_b) if two_b.is_integer() and b <= _MAX_FAST_POWER else -1
    return code, b


def _as_edges(edges: npt.ArrayLike, name: str) -> FloatArray:
    """Return validated bin edges: 1-D, at least 2, finite, strictly increasing."""
    e = np.ascontiguousarray(edges, dtype=np.float64)
    if e.ndim != 1 or e.size < 2:
        raise ValueError(f"{name} must be a 1-D array of at least 2 edges, got shape {e.shape}")
    if not np.isfinite(e).all():
        raise ValueError(f"{name} must be finite")
    if not (np.diff(e) > 0.0).all():
        raise ValueError(f"{name} must be strictly increasing")
    return e


# ------------------------------------------------------------------------------------------------
# Public API
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Cycles:
    """Rainflow cycles of a signal, in the order the algorithm extracts them.

    Attributes
    ----------
    ranges : ndarray of float64, shape (m,)
        Cycle ranges ``|x₁ − x₂|`` (peak to valley), in the signal's unit (e.g. m/s²).
    means : ndarray of float64, shape (m,)
        Cycle means ``(x₁ + x₂) / 2``, in the signal's unit.
    counts : ndarray of float64, shape (m,)
        1.0 for a closed cycle, 0.5 for a half cycle (of the residue, or a range that held the
        starting point).

    Notes
    -----
    The order is that of ``rainflow.extract_cycles``: closed cycles and starting half cycles as
    they are found, then the residue's half cycles from the oldest turning point to the newest.
    The attributes are read-only float64 views.
    """

    ranges: FloatArray
    means: FloatArray
    counts: FloatArray

    def __post_init__(self) -> None:
        for name in ("ranges", "means", "counts"):
            # A read-only view, so the caller's own arrays keep their flags.
            view = np.asarray(getattr(self, name), dtype=np.float64).view()
            view.flags.writeable = False
            object.__setattr__(self, name, view)
        n = self.ranges.shape
        if len(n) != 1 or self.means.shape != n or self.counts.shape != n:
            raise ValueError("ranges, means and counts must be 1-D arrays of the same length")

    def __len__(self) -> int:
        return int(self.ranges.shape[0])

    @property
    def total(self) -> float:
        """Number of cycles, a half cycle counting 0.5."""
        return float(self.counts.sum())

    def pseudo_damage(self, beta: float) -> float:
        """Return ``Σ counts · ranges**beta``, in (signal unit)^β (see :func:`pseudo_damage`)."""
        code, b = _exponent(beta)
        return float(_sum_damage(self.ranges, self.counts, code, b))

    @classmethod
    def concatenate(cls, parts: Sequence[Cycles]) -> Cycles:
        """Join the cycles of several signals, e.g. to bin them on common edges."""
        if not parts:
            return cls(np.empty(0), np.empty(0), np.empty(0))
        return cls(
            np.concatenate([p.ranges for p in parts]),
            np.concatenate([p.means for p in parts]),
            np.concatenate([p.counts for p in parts]),
        )


def turning_points(signal: npt.ArrayLike) -> FloatArray:
    """Return the turning points (reversals) of a signal.

    Parameters
    ----------
    signal : array_like of float, shape (n,)
        Samples, any unit.

    Returns
    -------
    ndarray of float64, shape (k,)
        The first sample, every sample where the slope changes sign, and the last sample. A run
        of equal values (plateau) counts once. ``n == 0`` gives an empty array, ``n == 1`` the
        sample itself.

    Raises
    ------
    ValueError
        If the signal is not 1-D or holds NaN or ±Inf.

    Notes
    -----
    The rule of ``rainflow.reversals``: samples equal to the previous kept value are skipped;
    a kept value ``x`` is a reversal when ``(x − x_before)·(x_after − x) < 0``. A constant signal
    gives its first and last samples (equal: one half cycle of range 0). As in the reference, a
    reversal between slopes so small (below ~1e-154) that their product underflows to zero is
    not seen; nothing physical lives there.

    Deliberate difference: for exactly two samples ``rainflow.reversals`` yields the first one
    only, so the pair is no cycle there. Here both are kept, as for every other length, so
    ``[a, b]`` is the half cycle ``|a − b|`` of ASTM E1049-85.
    """
    x = _as_signal(signal)
    n = x.shape[0]
    if n < 2:
        if n == 1 and not math.isfinite(x[0]):
            _raise_not_finite(x)
        return x.copy()
    out = np.empty(n + 1)
    k, finite = _turning_points_kernel(x, out)
    if not finite:
        _raise_not_finite(x)
    return out[:k].copy()


def pseudo_damage(signal: npt.ArrayLike, beta: float) -> float:
    """Return the rainflow pseudo-damage ``d = Σ nᵢ · Δᵢ^β`` of a signal.

    Parameters
    ----------
    signal : array_like of float, shape (n,)
        Response signal, e.g. a body or wheel acceleration in m/s².
    beta : float
        Basquin exponent β ≥ 0 (METHOD.md default 6).

    Returns
    -------
    float
        Pseudo-damage in (signal unit)^β, e.g. (m/s²)^β; 0.0 for fewer than two samples.

    Raises
    ------
    ValueError
        If the signal is not 1-D or holds NaN or ±Inf, or if beta is negative or not finite.

    Notes
    -----
    ``Δᵢ`` are rainflow *ranges* (not amplitudes: the factor 2^β cancels in every ratio);
    ``nᵢ = 1`` for closed cycles and 0.5 for half cycles (ASTM E1049-85 §5.4.4, see
    :func:`rainflow_cycles`). One compiled pass, in blocks: turning points of a block, then the
    three-point stack over them, adding each cycle's term as it closes; no cycle is stored.
    Integer and half-integer β ≤ 64 avoid ``pow`` (squaring, one sqrt), a few ulp from it.
    float64 throughout (Δ⁶ reaches 1e20). Equals ``Σ count · range**beta`` over
    ``rainflow.count_cycles`` to rounding, and :meth:`RainflowCounter.pseudo_damage` exactly.
    About 3 ms for 400 000 random samples (125× the ``rainflow`` package).
    """
    x = _as_signal(signal)
    code, b = _exponent(beta)
    if x.shape[0] < 2:
        if x.shape[0] == 1 and not math.isfinite(x[0]):
            _raise_not_finite(x)
        return 0.0
    damage, finite = _damage_whole(x, code, b)
    if not finite:
        _raise_not_finite(x)
    return float(damage)


def rainflow_cycles(signal: npt.ArrayLike) -> Cycles:
    """Return the rainflow cycles of a signal (ASTM E1049-85 §5.4.4).

    Parameters
    ----------
    signal : array_like of float, shape (n,)
        Samples, any unit.

    Returns
    -------
    Cycles
        Ranges, means (signal unit) and counts (1.0 or 0.5), in extraction order; empty for
        fewer than two samples.

    Raises
    ------
    ValueError
        If the signal is not 1-D or holds NaN or ±Inf.

    Notes
    -----
    Three-point algorithm on the turning points (:func:`turning_points`). Each point is pushed on
    a stack; ``X`` is the range of the two newest points, ``Y`` the range before it:

    1. fewer than 3 points on the stack, or ``X < Y``: read the next point;
    2. ``Y`` contains the starting point (3 points on the stack): count ``Y`` as a half cycle,
       discard the starting point, read the next point;
    3. otherwise count ``Y`` as one cycle, discard its two points, go to 1 (same newest point).

    After the last point, each range left on the stack (the residue) counts as a half cycle.
    ``X == Y`` counts ``Y``. This is ``rainflow.extract_cycles`` (same ranges, means, counts,
    order), except for two-sample signals (see :func:`turning_points`).
    """
    counter = RainflowCounter()
    counter.feed(signal)
    return counter.cycles()


def _bin_index(values: FloatArray, edges: FloatArray) -> npt.NDArray[np.intp]:
    """Return each value's bin under the histogram rule, -1 outside ``[edges[0], edges[-1]]``."""
    idx = np.searchsorted(edges, values, side="right") - 1
    idx[values == edges[-1]] = edges.size - 2  # the last bin is closed on the right
    idx[(values < edges[0]) | (values > edges[-1])] = -1
    return idx


def cycles_matrix(
    cycles: Cycles,
    range_edges: npt.ArrayLike,
    mean_edges: npt.ArrayLike,
    *,
    outside: OutsidePolicy = "raise",
) -> FloatArray:
    """Bin cycles into a range × mean rainflow matrix on given edges.

    Parameters
    ----------
    cycles : Cycles
        Cycles to bin: :func:`rainflow_cycles`, or several joined by ``Cycles.concatenate``.
    range_edges : array_like of float, shape (p + 1,)
        Strictly increasing bin edges of the range, signal unit.
    mean_edges : array_like of float, shape (q + 1,)
        Strictly increasing bin edges of the mean, signal unit.
    outside : {"raise", "drop"}
        Cycles whose range or mean lies outside the edges: ``"raise"`` (default) a ``ValueError``
        saying how many and how far out; ``"drop"`` leaves them out of the matrix.

    Returns
    -------
    ndarray of float64, shape (p, q)
        ``m[i, j]`` = Σ counts (a half cycle counts 0.5) of the cycles with range in bin ``i``
        and mean in bin ``j``.

    Raises
    ------
    ValueError
        Bad edges, or (``outside="raise"``) a cycle outside them.

    Notes
    -----
    Edge rule (that of ``numpy.histogram2d``): bin ``i`` is ``[e_i, e_{i+1})``, and the last bin
    is closed, ``[e_{p-1}, e_p]``. Matrices of several signals on the same edges add up to the
    matrix of all their cycles. Cycles outside the edges raise by default because silently losing
    them loses damage, and the largest ranges are the ones that matter most: let the range axis
    run from 0 to at least the largest range, or ask for ``outside="drop"`` explicitly.
    """
    re = _as_edges(range_edges, "range_edges")
    me = _as_edges(mean_edges, "mean_edges")
    if outside not in ("raise", "drop"):
        raise ValueError(f"outside must be 'raise' or 'drop', got {outside!r}")
    ri = _bin_index(cycles.ranges, re)
    mi = _bin_index(cycles.means, me)
    inside = (ri >= 0) & (mi >= 0)
    if outside == "raise" and not inside.all():
        out = ~inside
        raise ValueError(
            f"{int(out.sum())} cycle(s) (count {float(cycles.counts[out].sum()):g}) outside "
            f"the matrix edges: ranges up to {float(cycles.ranges[out].max()):g} for "
            f"[{re[0]:g}, {re[-1]:g}], means {float(cycles.means[out].min()):g} to "
            f"{float(cycles.means[out].max()):g} for [{me[0]:g}, {me[-1]:g}]; widen the edges "
            "or pass outside='drop'"
        )
    p, q = re.size - 1, me.size - 1
    flat = ri[inside] * q + mi[inside]
    matrix = np.bincount(flat, weights=cycles.counts[inside], minlength=p * q)
    return matrix.astype(np.float64, copy=False).reshape(p, q)


def rainflow_matrix(
    signal: npt.ArrayLike,
    range_edges: npt.ArrayLike,
    mean_edges: npt.ArrayLike,
    *,
    outside: OutsidePolicy = "raise",
) -> FloatArray:
    """Return the range × mean rainflow matrix of a signal on caller-given edges.

    Parameters
    ----------
    signal : array_like of float, shape (n,)
        Samples, any unit.
    range_edges : array_like of float, shape (p + 1,)
        Strictly increasing range bin edges, signal unit.
    mean_edges : array_like of float, shape (q + 1,)
        Strictly increasing mean bin edges, signal unit.
    outside : {"raise", "drop"}
        Cycles outside the edges raise ``ValueError`` (default) or are dropped.

    Returns
    -------
    ndarray of float64, shape (p, q)
        Cycle counts per (range, mean) bin, a half cycle counting 0.5.

    Raises
    ------
    ValueError
        Bad signal or edges, or (``outside="raise"``) a cycle outside the edges.

    Notes
    -----
    ``cycles_matrix(rainflow_cycles(signal), ...)``: bins half-open ``[e_i, e_{i+1})``, the last
    one closed, as ``numpy.histogram2d``; see :func:`cycles_matrix`.
    """
    return cycles_matrix(rainflow_cycles(signal), range_edges, mean_edges, outside=outside)


class RainflowCounter:
    """Streaming rainflow counter: feed a signal in chunks, then ask for cycles or damage.

    Feeding chunks ``a, b, …`` gives exactly what counting ``concatenate([a, b, …])`` at once
    gives: the same cycles in the same order, and a pseudo-damage equal bit for bit to
    :func:`pseudo_damage`. A query does not end the stream: it counts the residue as if the
    signal stopped after the last sample fed and leaves the state alone, so feeding can go on.

    Examples
    --------
    >>> counter = RainflowCounter()
    >>> for chunk in ([-2.0, 1.0, -3.0], [5.0, -1.0, 3.0, -4.0], [4.0, -2.0]):
    ...     counter.feed(chunk)
    >>> counter.pseudo_damage(1.0)  # Σ n·Δ of the ASTM E1049-85 example
    23.0

    Notes
    -----
    State between chunks: the previous sample, the pending turning-point candidate, the last
    non-zero slope and the residue stack (points not closed yet; a few dozen for a stationary
    signal). Closed cycles are stored as they are found (24 bytes each), so that β can be chosen
    at query time.
    """

    def __init__(self) -> None:
        self._n = 0
        self._prev = 0.0
        self._cand = 0.0
        self._d_last = 0.0
        self._stack = np.empty(64)
        self._lo = 0
        self._hi = 0
        # Closed cycles, one array per chunk, merged lazily by ``_closed``.
        self._ranges: list[FloatArray] = []
        self._means: list[FloatArray] = []
        self._counts: list[FloatArray] = []

    @property
    def n_samples(self) -> int:
        """Number of samples fed so far."""
        return self._n

    def feed(self, chunk: npt.ArrayLike) -> None:
        """Count the next chunk of the signal.

        Parameters
        ----------
        chunk : array_like of float, shape (k,)
            The samples that follow those already fed; k may be 0.

        Raises
        ------
        ValueError
            If the chunk is not 1-D or holds NaN or ±Inf; the counter is then left unchanged.
        """
        x = _as_signal(chunk, "chunk")
        k = x.shape[0]
        if k == 0:
            return
        if not np.isfinite(x).all():  # checked up front: the kernel edits the stack in place
            _raise_not_finite(x, "chunk")
        start = 0
        if self._n == 0:
            # The first sample is a turning point; the detector starts on it with no slope yet.
            self._stack[0] = x[0]
            self._lo, self._hi = 0, 1
            self._prev = self._cand = float(x[0])
            self._d_last = 0.0
            start = 1
        # One point pushed can close cycles of points pushed earlier: room for the whole stack.
        room = self._hi - self._lo + k
        out_r, out_m, out_c = np.empty(room), np.empty(room), np.empty(room)
        stack, lo, hi, prev, cand, d_last, nout, _, _ = _count(
            x,
            start,
            self._prev,
            self._cand,
            self._d_last,
            self._stack,
            self._lo,
            self._hi,
            _REC_CYCLES,
            -1,
            0.0,
            out_r,
            out_m,
            out_c,
        )
        self._stack, self._lo, self._hi = stack, int(lo), int(hi)
        self._prev, self._cand, self._d_last = float(prev), float(cand), float(d_last)
        self._n += k
        if nout:
            self._ranges.append(out_r[:nout].copy())
            self._means.append(out_m[:nout].copy())
            self._counts.append(out_c[:nout].copy())

    def _close(self, flush: bool) -> tuple[FloatArray, int, int, Cycles]:
        """End the signal on a copy of the state: push the last sample, maybe flush the residue.

        Returns the stack copy, its bounds and the cycles the closing produced. The counter is
        left unchanged.
        """
        size = self._hi - self._lo
        stack = np.empty(size + 1)
        stack[:size] = self._stack[self._lo : self._hi]
        # The push closes at most one cycle per point it removes, the flush one per pair left.
        r, m, c = np.empty(size + 1), np.empty(size + 1), np.empty(size + 1)
        lo, hi, nout = 0, size, 0
        if self._n >= 2:
            stack, lo, hi, nout, _ = _finish(
                stack, 0, size, self._prev, flush, _REC_CYCLES, -1, 0.0, r, m, c, 0, 0.0
            )
        return stack, int(lo), int(hi), Cycles(r[:nout], m[:nout], c[:nout])

    def _closed(self) -> Cycles:
        """Return the cycles closed so far (residue excluded), merging the per-chunk arrays."""
        if len(self._ranges) != 1:
            self._ranges = [np.concatenate([np.empty(0), *self._ranges])]
            self._means = [np.concatenate([np.empty(0), *self._means])]
            self._counts = [np.concatenate([np.empty(0), *self._counts])]
        return Cycles(self._ranges[0], self._means[0], self._counts[0])

    def residue(self) -> FloatArray:
        """Return the residue as it would be if the signal ended after the last sample fed.

        Returns
        -------
        ndarray of float64, shape (r,)
            The turning points whose successive ranges :meth:`cycles` counts as the final half
            cycles.
        """
        stack, lo, hi, _ = self._close(flush=False)
        return stack[lo:hi].copy()

    def cycles(self) -> Cycles:
        """Return all cycles of the signal fed so far, the residue counted as half cycles.

        Returns
        -------
        Cycles
            As :func:`rainflow_cycles` of the concatenated chunks: same cycles, same order.
        """
        _, _, _, tail = self._close(flush=True)
        return Cycles.concatenate([self._closed(), tail])

    def pseudo_damage(self, beta: float) -> float:
        """Return the pseudo-damage ``Σ nᵢ · Δᵢ^β`` of the signal fed so far.

        Parameters
        ----------
        beta : float
            Basquin exponent β ≥ 0.

        Returns
        -------
        float
            In (signal unit)^β; equal bit for bit to :func:`pseudo_damage` of the concatenated
            chunks (same terms, summed in the same order).
        """
        return self.cycles().pseudo_damage(beta)

    def matrix(
        self,
        range_edges: npt.ArrayLike,
        mean_edges: npt.ArrayLike,
        *,
        outside: OutsidePolicy = "raise",
    ) -> FloatArray:
        """Return the rainflow matrix of the signal fed so far (see :func:`cycles_matrix`)."""
        return cycles_matrix(self.cycles(), range_edges, mean_edges, outside=outside)
