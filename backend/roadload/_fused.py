"""Fused quarter-car simulation and rainflow pseudo-damage: one pass over the road heights.

The campaign only needs the pseudo-damage ``Σ nᵢ · Δᵢ^β`` of each response, never the response
itself. Simulating into an (n, k) array and then counting each column streams three 3.2 MB arrays
per 20 km profile through the caches, and with two processes on two cores the pipeline is memory
bound. `simulate_damage` instead runs the recursion over a block of samples that fits in L1 cache,
detects the turning points of each output in that block, pushes them on the output's rainflow
stack, and moves on: the only large array read is the road, and nothing large is written.

The numbers are those of the separate path, bit for bit: the block recursion repeats the arithmetic
of ``_quarter_car._modal_kernel`` / ``_dense_kernel`` term by term; the turning-point rule is that
of ``_rainflow._detect``, applied one sample at a time so that it runs inside the recursion loop
(whose latency-bound multiply-add chain leaves execution units free for it); and the stack, residue
and power kernels of ``_rainflow`` are reused unchanged, so every cycle's term is added in the same
order as :func:`roadload.pseudo_damage` adds it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from roadload._jit import njit
from roadload._quarter_car import DiscreteModel, _output_rows, simulate_discrete
from roadload._rainflow import _BLOCK, _REC_DAMAGE, _exponent, _finish, _stack_feed, pseudo_damage

__all__ = ["simulate_damage"]

FloatArray = npt.NDArray[np.float64]
HeightArray = npt.NDArray[np.float32] | npt.NDArray[np.float64]

_SAFE_MAGNITUDE = 1e150
"""Largest output magnitude the kernel vouches for; beyond it the separate path takes over."""

# Placeholders for the recursion the kernel does not run. Read-only like the model's own arrays,
# so that the modal and the dense call share one compiled signature.
_NO_BLOCKS = np.zeros((2, 2, 2))
_NO_BLOCKS.flags.writeable = False
_NO_PHI = np.zeros((4, 4))
_NO_PHI.flags.writeable = False


# ------------------------------------------------------------------------------------------------
# Compiled kernels
# ------------------------------------------------------------------------------------------------


@njit
def _turn(
    v: float, prev: float, cand: float, d_last: float, k: int, out: FloatArray
) -> tuple[int, float, float]:
    """Feed one sample ``v`` to a turning-point detector; return ``(k, cand, d_last)``.

    The rule of ``_rainflow._detect``, one sample at a time so that it runs inside the recursion
    loop: the pending candidate is written at ``out[k]`` and kept (``k + 1``) when the slope
    changes sign (``d_last · d < 0``, the product as in the reference, for ties and underflow); a
    sample equal to ``prev`` leaves the state alone, so a plateau yields its first sample once.
    Branch-free like ``_detect``. The caller sets ``prev = v`` afterwards.
    """
    d = v - prev
    out[k] = cand
    k += 1 if d_last * d < 0.0 else 0
    moved = d != 0.0
    return k, (v if moved else cand), (d if moved else d_last)


@njit
def _modal_block(
    blocks: FloatArray,
    beta: FloatArray,
    cm: FloatArray,
    dm: FloatArray,
    m: int,
    u: HeightArray,
    start: int,
    stop: int,
    u_ref: float,
    y_ref: FloatArray,
    bound: float,
    state: FloatArray,
    det: FloatArray,
    tps: FloatArray,
    counts: npt.NDArray[np.int64],
) -> bool:  # pragma: no cover - compiled; exercised through simulate_damage
    """Run ``u[start:stop]`` through the block-diagonal recursion, detecting turning points.

    Parameters
    ----------
    blocks, beta, cm, dm, m, u, u_ref, y_ref :
        As for ``_quarter_car._modal_kernel`` (``cm``, ``dm``, ``y_ref`` padded to 4 rows).
    start, stop : int
        Samples to run, at most ``tps.shape[1]``.
    bound : float
        Height deviations must stay below it (see `_damage_kernel`).
    state : ndarray of float64, shape (4,)
        Block coordinates ζ at ``start``; overwritten with those at ``stop``.
    det : ndarray of float64, shape (4, 3)
        Detector state ``(prev, cand, d_last)`` of each output (see ``_rainflow._detect``);
        updated in place.
    tps : ndarray of float64, shape (4, ≥ stop - start)
        Receives each output's turning points found in the block.
    counts : ndarray of int64, shape (4,)
        Receives the number of turning points of each output.

    Returns
    -------
    bool
        False if a height deviation ``|u[k] − u_ref|`` is NaN or not below ``bound``.

    Notes
    -----
    Every output and state expression is that of ``_modal_kernel``, term for term and in the same
    order, so each output sample is bit-identical to ``simulate_discrete``'s. The sample goes
    straight to its detector instead of memory. The coefficients are reloaded per block (a few
    dozen loads per 2048 samples) so that the loop keeps them in registers; the branches on m are
    loop-invariant and perfectly predicted.
    """
    a00 = blocks[0, 0, 0]
    a01 = blocks[0, 0, 1]
    a10 = blocks[0, 1, 0]
    a11 = blocks[0, 1, 1]
    b00 = blocks[1, 0, 0]
    b01 = blocks[1, 0, 1]
    b10 = blocks[1, 1, 0]
    b11 = blocks[1, 1, 1]
    g0 = beta[0]
    g1 = beta[1]
    g2 = beta[2]
    g3 = beta[3]
    c00, c01, c02, c03 = cm[0, 0], cm[0, 1], cm[0, 2], cm[0, 3]
    c10, c11, c12, c13 = cm[1, 0], cm[1, 1], cm[1, 2], cm[1, 3]
    c20, c21, c22, c23 = cm[2, 0], cm[2, 1], cm[2, 2], cm[2, 3]
    c30, c31, c32, c33 = cm[3, 0], cm[3, 1], cm[3, 2], cm[3, 3]
    d0, d1, d2, d3 = dm[0], dm[1], dm[2], dm[3]
    y0, y1, y2, y3 = y_ref[0], y_ref[1], y_ref[2], y_ref[3]
    s0 = state[0]
    s1 = state[1]
    s2 = state[2]
    s3 = state[3]
    p0, q0, l0 = det[0, 0], det[0, 1], det[0, 2]
    p1, q1, l1 = det[1, 0], det[1, 1], det[1, 2]
    p2, q2, l2 = det[2, 0], det[2, 1], det[2, 2]
    p3, q3, l3 = det[3, 0], det[3, 1], det[3, 2]
    k0 = k1 = k2 = k3 = 0
    ok = True
    for k in range(start, stop):
        uk = u[k] - u_ref  # a float32 height is widened (exactly) before the subtraction
        # NaN fails the comparison too; one flag, as in _modal_kernel, but with a finite bound
        ok = ok & (abs(uk) < bound)
        v = ((c00 * s0 + c01 * s1) + (c02 * s2 + c03 * s3)) + (d0 * uk + y0)
        k0, q0, l0 = _turn(v, p0, q0, l0, k0, tps[0])
        p0 = v
        if m > 1:
            v = ((c10 * s0 + c11 * s1) + (c12 * s2 + c13 * s3)) + (d1 * uk + y1)
            k1, q1, l1 = _turn(v, p1, q1, l1, k1, tps[1])
            p1 = v
        if m > 2:
            v = ((c20 * s0 + c21 * s1) + (c22 * s2 + c23 * s3)) + (d2 * uk + y2)
            k2, q2, l2 = _turn(v, p2, q2, l2, k2, tps[2])
            p2 = v
        if m > 3:
            v = ((c30 * s0 + c31 * s1) + (c32 * s2 + c33 * s3)) + (d3 * uk + y3)
            k3, q3, l3 = _turn(v, p3, q3, l3, k3, tps[3])
            p3 = v
        t0 = a00 * s0 + a01 * s1 + g0 * uk
        t1 = a10 * s0 + a11 * s1 + g1 * uk
        t2 = b00 * s2 + b01 * s3 + g2 * uk
        t3 = b10 * s2 + b11 * s3 + g3 * uk
        s0 = t0
        s1 = t1
        s2 = t2
        s3 = t3
    state[0] = s0
    state[1] = s1
    state[2] = s2
    state[3] = s3
    det[0, 0], det[0, 1], det[0, 2] = p0, q0, l0
    det[1, 0], det[1, 1], det[1, 2] = p1, q1, l1
    det[2, 0], det[2, 1], det[2, 2] = p2, q2, l2
    det[3, 0], det[3, 1], det[3, 2] = p3, q3, l3
    counts[0] = k0
    counts[1] = k1
    counts[2] = k2
    counts[3] = k3
    return ok


@njit
def _dense_block(
    phi: FloatArray,
    gamma: FloatArray,
    cm: FloatArray,
    dm: FloatArray,
    m: int,
    u: HeightArray,
    start: int,
    stop: int,
    u_ref: float,
    y_ref: FloatArray,
    bound: float,
    state: FloatArray,
    det: FloatArray,
    tps: FloatArray,
    counts: npt.NDArray[np.int64],
) -> bool:  # pragma: no cover - compiled; exercised through simulate_damage
    """As `_modal_block` with the full Φ: the arithmetic of ``_quarter_car._dense_kernel``."""
    p00, p01, p02, p03 = phi[0, 0], phi[0, 1], phi[0, 2], phi[0, 3]
    p10, p11, p12, p13 = phi[1, 0], phi[1, 1], phi[1, 2], phi[1, 3]
    p20, p21, p22, p23 = phi[2, 0], phi[2, 1], phi[2, 2], phi[2, 3]
    p30, p31, p32, p33 = phi[3, 0], phi[3, 1], phi[3, 2], phi[3, 3]
    g0, g1, g2, g3 = gamma[0], gamma[1], gamma[2], gamma[3]
    c00, c01, c02, c03 = cm[0, 0], cm[0, 1], cm[0, 2], cm[0, 3]
    c10, c11, c12, c13 = cm[1, 0], cm[1, 1], cm[1, 2], cm[1, 3]
    c20, c21, c22, c23 = cm[2, 0], cm[2, 1], cm[2, 2], cm[2, 3]
    c30, c31, c32, c33 = cm[3, 0], cm[3, 1], cm[3, 2], cm[3, 3]
    d0, d1, d2, d3 = dm[0], dm[1], dm[2], dm[3]
    y0, y1, y2, y3 = y_ref[0], y_ref[1], y_ref[2], y_ref[3]
    s0 = state[0]
    s1 = state[1]
    s2 = state[2]
    s3 = state[3]
    p0, q0, l0 = det[0, 0], det[0, 1], det[0, 2]
    p1, q1, l1 = det[1, 0], det[1, 1], det[1, 2]
    p2, q2, l2 = det[2, 0], det[2, 1], det[2, 2]
    p3, q3, l3 = det[3, 0], det[3, 1], det[3, 2]
    k0 = k1 = k2 = k3 = 0
    ok = True
    for k in range(start, stop):
        uk = u[k] - u_ref
        ok = ok & (abs(uk) < bound)
        v = ((c00 * s0 + c01 * s1) + (c02 * s2 + c03 * s3)) + (d0 * uk + y0)
        k0, q0, l0 = _turn(v, p0, q0, l0, k0, tps[0])
        p0 = v
        if m > 1:
            v = ((c10 * s0 + c11 * s1) + (c12 * s2 + c13 * s3)) + (d1 * uk + y1)
            k1, q1, l1 = _turn(v, p1, q1, l1, k1, tps[1])
            p1 = v
        if m > 2:
            v = ((c20 * s0 + c21 * s1) + (c22 * s2 + c23 * s3)) + (d2 * uk + y2)
            k2, q2, l2 = _turn(v, p2, q2, l2, k2, tps[2])
            p2 = v
        if m > 3:
            v = ((c30 * s0 + c31 * s1) + (c32 * s2 + c33 * s3)) + (d3 * uk + y3)
            k3, q3, l3 = _turn(v, p3, q3, l3, k3, tps[3])
            p3 = v
        t0 = (p00 * s0 + p01 * s1) + (p02 * s2 + p03 * s3) + g0 * uk
        t1 = (p10 * s0 + p11 * s1) + (p12 * s2 + p13 * s3) + g1 * uk
        t2 = (p20 * s0 + p21 * s1) + (p22 * s2 + p23 * s3) + g2 * uk
        t3 = (p30 * s0 + p31 * s1) + (p32 * s2 + p33 * s3) + g3 * uk
        s0 = t0
        s1 = t1
        s2 = t2
        s3 = t3
    state[0] = s0
    state[1] = s1
    state[2] = s2
    state[3] = s3
    det[0, 0], det[0, 1], det[0, 2] = p0, q0, l0
    det[1, 0], det[1, 1], det[1, 2] = p1, q1, l1
    det[2, 0], det[2, 1], det[2, 2] = p2, q2, l2
    det[3, 0], det[3, 1], det[3, 2] = p3, q3, l3
    counts[0] = k0
    counts[1] = k1
    counts[2] = k2
    counts[3] = k3
    return ok


@njit
def _damage_kernel(
    modal: bool,
    blocks: FloatArray,
    phi: FloatArray,
    g: FloatArray,
    cm: FloatArray,
    dm: FloatArray,
    m: int,
    u: HeightArray,
    u_ref: float,
    y_ref: FloatArray,
    bound: float,
    code: int,
    beta: float,
    damage: FloatArray,
) -> bool:  # pragma: no cover - compiled; exercised through simulate_damage
    """Simulate ``u`` (≥ 2 samples) block by block and count each output's rainflow damage.

    Parameters
    ----------
    modal : bool
        True: run the block-diagonal recursion on ``blocks`` (2, 2, 2), ``g`` being the modal
        input vector of ``DiscreteModel._modal`` and ``cm`` equal to ``C T``; ``phi`` is unused.
        False: run the dense recursion on ``phi`` (4, 4), ``g`` being Γ and ``cm`` C; ``blocks``
        is unused. Both start from the zero state.
    blocks, phi, g, cm, dm, m, u, u_ref, y_ref :
        As for ``_quarter_car._modal_kernel`` (``cm``, ``dm``, ``y_ref`` padded to 4 rows).
    bound : float
        Magnitude that the height deviations and the states must stay below (see Notes).
    code, beta :
        Exponent (see ``_rainflow._power``).
    damage : ndarray of float64, shape (≥ m,)
        Receives the pseudo-damage of each output.

    Returns
    -------
    bool
        False, and counting stopped, if a height deviation or a state reached ``bound`` (or is
        NaN): the caller then takes the separate path, which raises or returns exactly what it
        would.

    Notes
    -----
    Per output this is ``_rainflow._damage_whole`` on the simulated signal: the first sample is
    the stack's first point, the detector starts on it with no slope (its own turn in the loop
    then changes nothing), each block's turning points go through ``_stack_feed``, and ``_finish``
    pushes the last sample and counts the residue as half cycles. The detector state carries
    across blocks exactly, so the block size does not change the result.

    Finiteness. ``pseudo_damage`` probes every sample; doing that per output here would cost
    ~6 % of the kernel. Instead the height deviations are bounded per sample (one flag, as the
    recursion kernels already keep) and the states at every block end. A NaN or ±Inf state never
    turns finite again (NaN absorbs; ±Inf times a coefficient is ±Inf or NaN), so a block end
    sees any non-finite state; and the caller picks ``bound = 1e150 / (1 + Σ|C row| + |D|)``,
    so that heights and states below it give outputs below 1e150. What this cannot see is a
    state that grows 1e150-fold and shrinks back within one block of 2048 samples, which no
    stable model does (a quarter car's transient growth is a few units).

    The stacks are sized for the worst case, one point per sample plus the first and the last:
    ``hi`` never exceeds that, so no reallocation or compaction is needed. Only the pages actually
    used are touched (a few dozen points for a road response).
    """
    n = u.shape[0]
    state = np.zeros(4)
    det = np.zeros((4, 3))
    tps = np.empty((4, _BLOCK))
    counts = np.zeros(4, dtype=np.int64)
    stacks = np.empty((m, n + 2))
    lo = np.zeros(m, dtype=np.int64)
    hi = np.ones(m, dtype=np.int64)
    none = np.empty(0)
    uk0 = u[0] - u_ref
    for j in range(m):
        # Output sample 0, evaluated as the loop evaluates it from the zero state.
        y_first = ((cm[j, 0] * 0.0 + cm[j, 1] * 0.0) + (cm[j, 2] * 0.0 + cm[j, 3] * 0.0)) + (
            dm[j] * uk0 + y_ref[j]
        )
        stacks[j, 0] = y_first  # the first sample is always a turning point
        det[j, 0] = y_first
        det[j, 1] = y_first
        det[j, 2] = 0.0
        damage[j] = 0.0
    s = 0
    while s < n:
        e = min(n, s + _BLOCK)
        if modal:
            ok = _modal_block(
                blocks, g, cm, dm, m, u, s, e, u_ref, y_ref, bound, state, det, tps, counts
            )
        else:
            ok = _dense_block(
                phi, g, cm, dm, m, u, s, e, u_ref, y_ref, bound, state, det, tps, counts
            )
        for i in range(4):
            ok = ok and abs(state[i]) < bound
        if not ok:
            return False
        for j in range(m):
            lo[j], hi[j], _, damage[j] = _stack_feed(
                tps[j], counts[j], stacks[j], lo[j], hi[j], _REC_DAMAGE, code, beta,
                none, none, none, 0, damage[j],
            )  # fmt: skip
        s = e
    for j in range(m):
        # det[j, 0] is the last output sample: push it and count the residue as half cycles.
        _, _, _, _, damage[j] = _finish(
            stacks[j], lo[j], hi[j], det[j, 0], True, _REC_DAMAGE, code, beta,
            none, none, none, 0, damage[j],
        )  # fmt: skip
    return True


# ------------------------------------------------------------------------------------------------
# Public API
# ------------------------------------------------------------------------------------------------


def _heights(u: npt.ArrayLike) -> HeightArray:
    """Return ``u`` as a contiguous 1-D float32 or float64 array (float32 is kept, not cast)."""
    arr = np.asarray(u)
    if arr.dtype != np.float32:
        arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"road heights must be a 1-D array, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError("road heights are empty")
    return np.ascontiguousarray(arr)


def _state_bound(cm: FloatArray, dm: FloatArray) -> float:
    """Return the bound on |height deviation| (m) and |state| under which |y| < 2e150.

    ``|y_j| ≤ Σᵢ |c_ji| |sᵢ| + |d_j| |uk| + |y_ref_j|``, and ``|y_ref| < 1e150`` is checked apart.
    """
    return _SAFE_MAGNITUDE / (1.0 + float(np.abs(cm).sum(axis=1).max()) + float(np.abs(dm).max()))


def _separate(
    model: DiscreteModel, u: HeightArray, beta: float, outputs: Sequence[str]
) -> FloatArray:
    """Return the damages the separate path gives: simulate into memory, count each output."""
    y = simulate_discrete(model, u.astype(np.float64), outputs=outputs)
    return np.array([pseudo_damage(y[:, k], beta) for k in range(y.shape[1])])


def simulate_damage(
    model: DiscreteModel,
    u: npt.ArrayLike,
    beta: float,
    *,
    outputs: Sequence[str],
) -> FloatArray:
    """Return the rainflow pseudo-damage of quarter-car outputs without storing the outputs.

    Parameters
    ----------
    model : DiscreteModel
        From `roadload.discretize`.
    u : array_like of float32 or float64, shape (n,)
        Road height under the tyre at each sample, m (finite, non-empty). A float32 array is read
        as it is (``generate_profile(..., dtype=np.float32)``), without a float64 copy; other
        dtypes are converted to float64.
    beta : float
        Basquin exponent β ≥ 0.
    outputs : sequence of str
        Names from `roadload.OUTPUTS`, in the order wanted.

    Returns
    -------
    numpy.ndarray of float64, shape (len(outputs),)
        Pseudo-damage ``Σ nᵢ · Δᵢ^β`` of each output, in (output unit)^β: (m/s²)^β for the
        accelerations, m^β for the displacements; 0.0 each for a single sample.

    Raises
    ------
    ValueError
        As the separate path raises: empty, non-1-D or non-finite heights, unknown or duplicate
        output names, a negative or non-finite β, or an output that overflows.

    Notes
    -----
    Equals, bit for bit, ::

        y = simulate_discrete(model, np.asarray(u, dtype=np.float64), outputs=outputs)
        np.array([pseudo_damage(y[:, k], beta) for k in range(len(outputs))])

    i.e. the recursion starts at rest on ``u[0]`` (it runs on ``u − u[0]`` from a zero state and
    adds ``dc_gain · u[0]``), in the block-diagonal coordinates when the model has them, and each
    output is counted as ASTM E1049-85 rainflow with the residue as half cycles (see
    :func:`roadload.pseudo_damage`). One pass over ``u`` in blocks of 2048 samples. For a 20 km
    profile and two outputs, measured on the reference machine: 4.2 ms against 5.1 ms for the
    separate path on a warm cache, and about 5 ms against 10 ms inside the campaign's pipeline,
    where the separate path's 3.2 MB arrays compete for cache and memory bandwidth with the
    generator's.

    Signals of fewer than two samples, and heights or states that leave the kernel's safe range
    (NaN, ±Inf, or magnitudes at which an output could overflow), are handed to the separate
    path itself, so that errors and edge cases are exactly its own.
    """
    rows = _output_rows(outputs)
    uu = _heights(u)
    # The kernel always sees a read-only view: numba compiles one variant per writeable flag,
    # and one per dtype is enough (it is what the campaign's warm-up loads before forking).
    heights = uu.view()
    heights.flags.writeable = False
    code, b = _exponent(beta)
    m = len(rows)
    u_ref = float(uu[0])
    cm = np.zeros((4, 4))
    dm = np.zeros(4)
    y_ref = np.zeros(4)
    cm[:m] = model.c[rows]
    dm[:m] = model.d[rows]
    with np.errstate(over="ignore", invalid="ignore"):
        y_ref[:m] = model._dc_gain[rows] * u_ref
    if uu.size < 2 or not np.all(np.abs(y_ref) < _SAFE_MAGNITUDE):  # also False for NaN
        return _separate(model, uu, b, outputs)
    modal = model._modal
    damage = np.zeros(m)
    if modal is not None:
        cmt = np.ascontiguousarray(cm @ modal.t)
        ok = _damage_kernel(
            True, modal.blocks, _NO_PHI, modal.beta, cmt, dm, m, heights, u_ref, y_ref,
            _state_bound(cmt, dm), code, b, damage,
        )  # fmt: skip
    else:
        ok = _damage_kernel(
            False, _NO_BLOCKS, model.phi, model.gamma, cm, dm, m, heights, u_ref, y_ref,
            _state_bound(cm, dm), code, b, damage,
        )  # fmt: skip
    if not ok:
        return _separate(model, uu, b, outputs)
    return damage
