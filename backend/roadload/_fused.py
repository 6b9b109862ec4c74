"""Fused quarter-car simulation and rainflow pseudo-damage: one pass over the road heights.

The campaign only needs the pseudo-damage ``Σ nᵢ · Δᵢ^β`` of each response, never the response
itself. Simulating into an (n, k) array and then counting each column streams three 3.2 MB arrays
per 20 km profile through the caches, and with two processes on two cores the pipeline is memory
bound. `simulate_damage` instead runs the recursion over a block of samples that fits in L1 cache,
detects the turning points of each output in that block, pushes them on the output's rainflow
stack, and moves on: the only large array read is the road, and nothing large is written.

The numbers are those of the separate path, bit for bit: the block recursion repeats the arithmetic
of ``_quarter_car._modal_kernel`` / ``_dense_kernel`` term by term (it stores the states, and the
outputs are formed from them afterwards with the same expressions); the turning-point rule and
arithmetic are those of ``_rainflow._detect``; the stack step is ``_rainflow._stack_feed``'s, with
the two newest points held in registers; and the residue and power kernels of ``_rainflow`` are
reused unchanged, so every cycle's term is added in the same order as
:func:`roadload.pseudo_damage` adds it. No kernel uses ``fastmath``: it would let the compiler
reassociate or fuse the sums, and the damage would then no longer be the separate path's.

Each block is run as four loops rather than one (see `_damage_kernel`): a single loop doing the
recursion, the outputs and the detection per sample took ~2.5 times as long as the recursion alone
(measured: 3.2 against 1.3 ms per 20 km profile and two outputs). Split, the recursion runs at its
latency, the outputs on SIMD lanes, the detection branch-free, and the data-dependent branches of
the stack see only the turning points.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from roadload._jit import njit
from roadload._quarter_car import DiscreteModel, _output_rows, simulate_discrete
from roadload._rainflow import _REC_DAMAGE, _exponent, _finish, _power, pseudo_damage

__all__ = ["simulate_damage"]

FloatArray = npt.NDArray[np.float64]
HeightArray = npt.NDArray[np.float32] | npt.NDArray[np.float64]

_KERNEL_BLOCK = 512
"""Samples per block of `_damage_kernel`: its five state rows and two 1-D buffers (28 KB) stay in
L1 cache between the loops that write and read them. Measured: 512 is 1–2 % faster than 256 and
than 1024 to 4096."""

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
def _modal_states(
    blocks: FloatArray,
    beta: FloatArray,
    u: HeightArray,
    start: int,
    stop: int,
    u_ref: float,
    bound: float,
    state: FloatArray,
    buf: FloatArray,
) -> bool:  # pragma: no cover - compiled; exercised through simulate_damage
    """Run ``u[start:stop]`` through the block-diagonal recursion, storing every state.

    Parameters
    ----------
    blocks, beta, u, u_ref :
        As for ``_quarter_car._modal_kernel``.
    start, stop : int
        Samples to run, at most ``buf.shape[1]``.
    bound : float
        Height deviations must stay below it (see `_damage_kernel`).
    state : ndarray of float64, shape (4,)
        Block coordinates ζ at ``start``; overwritten with those at ``stop``.
    buf : ndarray of float64, shape (5, ≥ stop - start)
        Receives, in column ``k - start``, the state ζ before sample ``k`` is applied (rows 0–3)
        and the height deviation ``u[k] − u_ref`` in m (row 4).

    Returns
    -------
    bool
        False if a height deviation ``|u[k] − u_ref|`` is NaN or not below ``bound``.

    Notes
    -----
    This loop is bound by the latency of the state update (multiply, add, add per sample), so it
    does nothing else: the outputs, which depend on the state but feed nothing back, are formed
    afterwards by `_output_row` in a loop that vectorises. The state expressions are those of
    ``_modal_kernel``, term for term and in the same order.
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
    s0 = state[0]
    s1 = state[1]
    s2 = state[2]
    s3 = state[3]
    z0 = buf[0]
    z1 = buf[1]
    z2 = buf[2]
    z3 = buf[3]
    zu = buf[4]
    ok = True
    for k in range(start, stop):
        i = k - start
        uk = u[k] - u_ref  # a float32 height is widened (exactly) before the subtraction
        # NaN fails the comparison too; one flag, as in _modal_kernel, but with a finite bound
        ok = ok & (abs(uk) < bound)
        z0[i] = s0
        z1[i] = s1
        z2[i] = s2
        z3[i] = s3
        zu[i] = uk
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
    return ok


@njit
def _dense_states(
    phi: FloatArray,
    gamma: FloatArray,
    u: HeightArray,
    start: int,
    stop: int,
    u_ref: float,
    bound: float,
    state: FloatArray,
    buf: FloatArray,
) -> bool:  # pragma: no cover - compiled; exercised through simulate_damage
    """As `_modal_states` with the full Φ: the arithmetic of ``_quarter_car._dense_kernel``."""
    p00, p01, p02, p03 = phi[0, 0], phi[0, 1], phi[0, 2], phi[0, 3]
    p10, p11, p12, p13 = phi[1, 0], phi[1, 1], phi[1, 2], phi[1, 3]
    p20, p21, p22, p23 = phi[2, 0], phi[2, 1], phi[2, 2], phi[2, 3]
    p30, p31, p32, p33 = phi[3, 0], phi[3, 1], phi[3, 2], phi[3, 3]
    g0, g1, g2, g3 = gamma[0], gamma[1], gamma[2], gamma[3]
    s0 = state[0]
    s1 = state[1]
    s2 = state[2]
    s3 = state[3]
    z0 = buf[0]
    z1 = buf[1]
    z2 = buf[2]
    z3 = buf[3]
    zu = buf[4]
    ok = True
    for k in range(start, stop):
        i = k - start
        uk = u[k] - u_ref
        ok = ok & (abs(uk) < bound)
        z0[i] = s0
        z1[i] = s1
        z2[i] = s2
        z3[i] = s3
        zu[i] = uk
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
    return ok


@njit
def _output_row(
    buf: FloatArray,
    n: int,
    cm: FloatArray,
    dm: FloatArray,
    y_ref: FloatArray,
    j: int,
    y: FloatArray,
) -> None:  # pragma: no cover - compiled; exercised through simulate_damage
    """Write output ``j`` of the ``n`` states stored in ``buf`` (see `_modal_states`) to ``y``.

    The expression is that of the recursion kernels, term for term and in the same order, so
    each sample is bit-identical to ``simulate_discrete``'s. Samples do not depend on each other,
    so the loop runs on SIMD lanes; without ``fastmath`` no term is reassociated or fused.
    """
    c0 = cm[j, 0]
    c1 = cm[j, 1]
    c2 = cm[j, 2]
    c3 = cm[j, 3]
    d = dm[j]
    yr = y_ref[j]
    z0 = buf[0]
    z1 = buf[1]
    z2 = buf[2]
    z3 = buf[3]
    zu = buf[4]
    for i in range(n):
        y[i] = ((c0 * z0[i] + c1 * z1[i]) + (c2 * z2[i] + c3 * z3[i])) + (d * zu[i] + yr)


@njit
def _turning_points(
    y: FloatArray, n: int, det: FloatArray, out: FloatArray
) -> int:  # pragma: no cover - compiled; exercised through simulate_damage
    """Write the turning points of ``y[:n]`` to ``out`` and return their number.

    ``det`` holds the detector state ``(prev, cand, d_last)`` (see ``_rainflow._detect``) and is
    updated in place, so a signal cut into blocks gives the turning points of the whole. The rule
    and the arithmetic are those of ``_detect``: the pending candidate is written at ``out[k]``
    and kept when ``d_last · d < 0``; a sample equal to ``prev`` leaves the state alone. No branch
    depends on the data. Finiteness is the caller's (see `_damage_kernel`), so the NaN probe of
    ``_detect`` is left out.
    """
    prev = det[0]
    cand = det[1]
    d_last = det[2]
    k = 0
    for i in range(n):
        v = y[i]
        d = v - prev
        out[k] = cand
        k += 1 if d_last * d < 0.0 else 0
        moved = d != 0.0
        cand = v if moved else cand
        d_last = d if moved else d_last
        prev = v
    det[0] = prev
    det[1] = cand
    det[2] = d_last
    return k


@njit
def _stack_damage(
    points: FloatArray,
    npoints: int,
    stack: FloatArray,
    lo: int,
    hi: int,
    code: int,
    beta: float,
    damage: float,
) -> tuple[int, int, float]:  # pragma: no cover - compiled; exercised through simulate_damage
    """Push turning points on the residue stack, adding the damage of the cycles they close.

    Parameters
    ----------
    points : ndarray of float64
        Turning points; ``points[:npoints]`` are pushed in order.
    npoints : int
        Number of points to push.
    stack : ndarray of float64
        Residue stack ``stack[lo:hi]`` (``hi − lo ≥ 1``, ``lo ≥ 1``), with room for
        ``hi + npoints`` entries.
    lo, hi : int
        Stack bounds.
    code, beta :
        Exponent (see ``_rainflow._power``).
    damage : float
        Running pseudo-damage.

    Returns
    -------
    tuple
        ``(lo, hi, damage)``.

    Notes
    -----
    ``_rainflow._stack_feed`` with the damage recorder, step for step: the same comparisons, the
    same cycles in the same order, each added as ``count · range**beta`` (``1.0 · r`` is ``r``
    exactly), so the sum is bit-identical. It only keeps the two newest points in registers
    (``a`` below ``b``), so that the comparisons do not wait for a store to reach a load; the
    stack is still written on every push and read back after a full cycle removes two points.
    ``stack[hi − 2]`` is read even when the stack holds one point (``lo ≥ 1`` keeps it in the
    array); it is not used then.
    """
    b = stack[hi - 1]
    a = stack[hi - 2]
    for j in range(npoints):
        point = points[j]
        while hi - lo >= 2:
            big_y = abs(b - a)
            if abs(point - b) < big_y:
                break
            if hi - lo == 2:
                # Y holds the starting point: half cycle, the starting point leaves the stack.
                damage += 0.5 * _power(big_y, code, beta)
                lo += 1
                break
            damage += 1.0 * _power(big_y, code, beta)
            hi -= 2
            b = stack[hi - 1]
            a = stack[hi - 2]
        stack[hi] = point
        hi += 1
        a = b
        b = point
    return lo, hi, damage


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
    Per block of `_KERNEL_BLOCK` samples, four loops, each simple enough to run at its own limit:
    the recursion stores its states (`_modal_states`, latency-bound); each output is formed from
    them (`_output_row`, vectorised); its turning points are extracted (`_turning_points`,
    branch-free); and only those (about 1 sample in 3 to 8 for a road response) go through the
    branchy stack (`_stack_damage`). Per output this is ``_rainflow._damage_whole`` on the
    simulated signal: the first sample is the stack's first point, the detector starts on it
    with no slope (its own turn in the loop then changes nothing), and ``_finish`` pushes the
    last sample and counts the residue as half cycles. The detector and stack states carry
    across blocks exactly, so the block size does not change the result.

    Finiteness. ``pseudo_damage`` probes every sample; doing that per output here would cost
    ~6 % of the kernel. Instead the height deviations are bounded per sample (one flag, as the
    recursion kernels already keep) and the states at every block end. A NaN or ±Inf state never
    turns finite again (NaN absorbs; ±Inf times a coefficient is ±Inf or NaN), so a block end
    sees any non-finite state; and the caller picks ``bound = 1e150 / (1 + Σ|C row| + |D|)``,
    so that heights and states below it give outputs below 1e150. What this cannot see is a
    state that grows 1e150-fold and shrinks back within one block, which no stable model does
    (a quarter car's transient growth is a few units).

    The stacks are sized for the worst case, one point per sample plus the first and the last,
    above one unused slot (index 0, so that `_stack_damage` may read below a one-point stack):
    ``hi`` never exceeds that, so no reallocation or compaction is needed. Only the pages
    actually used are touched (a few dozen points for a road response).
    """
    n = u.shape[0]
    state = np.zeros(4)
    det = np.zeros((4, 3))
    buf = np.empty((5, _KERNEL_BLOCK))
    y = np.empty(_KERNEL_BLOCK)
    tps = np.empty(_KERNEL_BLOCK)
    stacks = np.empty((m, n + 3))
    lo = np.ones(m, dtype=np.int64)
    hi = np.full(m, 2, dtype=np.int64)
    none = np.empty(0)
    uk0 = u[0] - u_ref
    for j in range(m):
        # Output sample 0, evaluated as the loop evaluates it from the zero state.
        y_first = ((cm[j, 0] * 0.0 + cm[j, 1] * 0.0) + (cm[j, 2] * 0.0 + cm[j, 3] * 0.0)) + (
            dm[j] * uk0 + y_ref[j]
        )
        stacks[j, 0] = y_first  # the unused slot, set so that no uninitialised value is read
        stacks[j, 1] = y_first  # the first sample is always a turning point
        det[j, 0] = y_first
        det[j, 1] = y_first
        det[j, 2] = 0.0
        damage[j] = 0.0
    s = 0
    while s < n:
        e = min(n, s + _KERNEL_BLOCK)
        if modal:
            ok = _modal_states(blocks, g, u, s, e, u_ref, bound, state, buf)
        else:
            ok = _dense_states(phi, g, u, s, e, u_ref, bound, state, buf)
        for i in range(4):
            ok = ok and abs(state[i]) < bound
        if not ok:
            return False
        for j in range(m):
            _output_row(buf, e - s, cm, dm, y_ref, j, y)
            count = _turning_points(y, e - s, det[j], tps)
            lo[j], hi[j], damage[j] = _stack_damage(
                tps, count, stacks[j], lo[j], hi[j], code, beta, damage[j]
            )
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
    :func:`roadload.pseudo_damage`). One pass over ``u`` in blocks of `_KERNEL_BLOCK` samples.
    For a 20 km profile (400 000 float32 heights, FOH model at 50 km/h) and the two accelerations,
    measured on the reference machine: 4.1–4.2 ms, against 5.0 ms for the previous single-loop
    kernel and 5.1 ms for the separate path on a warm cache; inside the campaign's pipeline the
    separate path's 3.2 MB arrays also compete for cache and memory bandwidth with the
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
