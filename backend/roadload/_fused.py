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

On request (``simulate_damage(..., spectra=...)``) the same pass also bins every cycle on
log-spaced range bins fixed in advance (`RangeBins`), keeping per bin the count, Σ range and
Σ range² (`RangeSpectrum`), from which the damage at any β is recovered (`RangeSpectrum.damage`).
That path is a kernel of its own, `_damage_spectra_kernel`: the damage-only call keeps its
numbers and its speed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Final, Literal, overload

import numpy as np
import numpy.typing as npt

from roadload._jit import njit
from roadload._quarter_car import (
    ALL_OUTPUTS,
    DiscreteModel,
    _kernel_rows,
    _output_rows,
    simulate_discrete,
)
from roadload._rainflow import (
    _REC_CYCLES,
    _REC_DAMAGE,
    Cycles,
    _exponent,
    _finish,
    _power,
    pseudo_damage,
    rainflow_cycles,
)

__all__ = [
    "DEFAULT_RANGE_SPANS",
    "RangeBins",
    "RangeSpectrum",
    "default_range_bins",
    "simulate_damage",
]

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
def _range_bin(
    r: float,
    edges: FloatArray,
    lut: npt.NDArray[np.int64],
    key0: int,
    shift: int,
    nbins: int,
    cell: FloatArray,
    bits: npt.NDArray[np.int64],
) -> int:  # pragma: no cover - compiled; exercised through simulate_damage
    """Return the bin of range ``r`` ≥ 0: 0 below ``edges[0]``, ``nbins + 1`` from ``edges[nbins]``.

    Bin ``i`` (1 ≤ i ≤ nbins) is ``[edges[i − 1], edges[i])``: ``searchsorted(edges, r, "right")``.

    Notes
    -----
    No logarithm: the float64 bits of a positive number increase with it, so the exponent and the
    top mantissa bits, ``bits >> shift``, name a cell of relative width at most ``2**(shift − 52)``
    (see `RangeBins`). The cells are narrower than the bins, so a cell holds at most one edge:
    ``lut`` gives the bin of the cell's smallest value and one comparison with the next edge
    settles the rest. ``cell`` and ``bits`` are one float64 and its int64 view, the bit cast.
    """
    if r < edges[0]:
        return 0
    if r >= edges[nbins]:
        return nbins + 1
    cell[0] = r
    i = int(lut[(bits[0] >> shift) - key0])
    return i + 1 if r >= edges[i] else i


@njit
def _stack_damage_binned(
    points: FloatArray,
    npoints: int,
    stack: FloatArray,
    lo: int,
    hi: int,
    code: int,
    beta: float,
    damage: float,
    edges: FloatArray,
    lut: npt.NDArray[np.int64],
    key0: int,
    shift: int,
    nbins: int,
    cell: FloatArray,
    bits: npt.NDArray[np.int64],
    moments: FloatArray,
) -> tuple[int, int, float]:  # pragma: no cover - compiled; exercised through simulate_damage
    """`_stack_damage`, also adding each cycle to its range bin's count and range moments.

    The comparisons, the cycles and the damage terms are those of `_stack_damage`, in the same
    order. ``moments`` is (3, bins): for the cycle's bin ``i`` (`_range_bin`) ``moments[0, i]``
    gains its count ``n`` (1.0, or 0.5 for a half cycle), ``moments[1, i]`` ``n·r`` and
    ``moments[2, i]`` ``n·r·r``, ``r`` the range.
    """
    b = stack[hi - 1]
    a = stack[hi - 2]
    for j in range(npoints):
        point = points[j]
        while hi - lo >= 2:
            big_y = abs(b - a)
            if abs(point - b) < big_y:
                break
            i = _range_bin(big_y, edges, lut, key0, shift, nbins, cell, bits)
            if hi - lo == 2:
                damage += 0.5 * _power(big_y, code, beta)
                moments[0, i] += 0.5
                moments[1, i] += 0.5 * big_y
                moments[2, i] += 0.5 * big_y * big_y
                lo += 1
                break
            damage += 1.0 * _power(big_y, code, beta)
            moments[0, i] += 1.0
            moments[1, i] += big_y
            moments[2, i] += big_y * big_y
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
    """`_damage_spectra_kernel` without spectra: the pseudo-damage only (the campaign's path).

    Its own entry point, so that the damage-only call keeps its signature: the spectra arrays
    have zero rows, and the only trace of them is one branch per block and output, always taken
    the same way (measured: no change in the time per profile).
    """
    no_edges = np.zeros((0, 1))
    no_lut = np.zeros((0, 1), dtype=np.int64)
    no_moments = np.zeros((0, 3, 1))
    return _damage_spectra_kernel(
        modal, blocks, phi, g, cm, dm, m, u, u_ref, y_ref, bound, code, beta, damage,
        no_edges, no_lut, no_lut, no_moments,
    )  # fmt: skip


@njit
def _damage_spectra_kernel(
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
    edges: FloatArray,
    lut: npt.NDArray[np.int64],
    tables: npt.NDArray[np.int64],
    moments: npt.NDArray[np.float64],
) -> bool:  # pragma: no cover - compiled; exercised through simulate_damage
    """Simulate ``u`` (≥ 2 samples) block by block; count each output's damage and spectrum.

    Parameters
    ----------
    modal : bool
        True: run the block-diagonal recursion on ``blocks`` (2, 2, 2), ``g`` being the modal
        input vector of ``DiscreteModel._modal`` and ``cm`` equal to ``C T``; ``phi`` is unused.
        False: run the dense recursion on ``phi`` (4, 4), ``g`` being Γ and ``cm`` C; ``blocks``
        is unused. Both start from the zero state.
    blocks, phi, g, cm, dm, m, u, u_ref, y_ref :
        As for ``_quarter_car._modal_kernel``, but ``m`` is not limited to 4 (``cm``, ``dm``,
        ``y_ref`` have at least ``m`` rows; see ``_quarter_car._kernel_rows``).
    bound : float
        Magnitude that the height deviations and the states must stay below (see Notes).
    code, beta :
        Exponent (see ``_rainflow._power``).
    damage : ndarray of float64, shape (≥ m,)
        Receives the pseudo-damage of each output.
    edges, lut, tables, moments :
        Range spectra, or arrays of zero rows for none. Row ``j`` belongs to output ``j``: the
        bin edges (`RangeBins.edges`, padded), the cell → bin table, ``(key0, shift, nbins)`` of
        `_range_bin`, and the spectrum (3, bins), zeroed here: per bin Σ n, Σ n·r, Σ n·r²
        (`RangeSpectrum`). With spectra every stack step is `_stack_damage_binned`'s, and the
        damage stays bit for bit the one without.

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
    det = np.zeros((m, 3))
    buf = np.empty((5, _KERNEL_BLOCK))
    y = np.empty(_KERNEL_BLOCK)
    tps = np.empty(_KERNEL_BLOCK)
    stacks = np.empty((m, n + 3))
    lo = np.ones(m, dtype=np.int64)
    hi = np.full(m, 2, dtype=np.int64)
    none = np.empty(0)
    binned = moments.shape[0] > 0
    cell = np.empty(1)
    bits = cell.view(np.int64)
    if binned:
        moments[:m] = 0.0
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
            if binned:
                lo[j], hi[j], damage[j] = _stack_damage_binned(
                    tps, count, stacks[j], lo[j], hi[j], code, beta, damage[j],
                    edges[j], lut[j], tables[j, 0], tables[j, 1], tables[j, 2], cell, bits,
                    moments[j],
                )  # fmt: skip
            else:
                lo[j], hi[j], damage[j] = _stack_damage(
                    tps, count, stacks[j], lo[j], hi[j], code, beta, damage[j]
                )
        s = e
    for j in range(m):
        # det[j, 0] is the last output sample: push it and count the residue as half cycles.
        if not binned:
            _, _, _, _, damage[j] = _finish(
                stacks[j], lo[j], hi[j], det[j, 0], True, _REC_DAMAGE, code, beta,
                none, none, none, 0, damage[j],
            )  # fmt: skip
            continue
        # The same cycles recorded instead of summed, then summed in their order: the same
        # terms added in the same sequence as the _REC_DAMAGE call above adds them.
        room = hi[j] - lo[j] + 1
        out_r, out_m, out_c = np.empty(room), np.empty(room), np.empty(room)
        _, _, _, nout, _ = _finish(
            stacks[j], lo[j], hi[j], det[j, 0], True, _REC_CYCLES, code, beta,
            out_r, out_m, out_c, 0, 0.0,
        )  # fmt: skip
        for k in range(nout):
            damage[j] += out_c[k] * _power(out_r[k], code, beta)
            i = _range_bin(
                out_r[k], edges[j], lut[j], tables[j, 0], tables[j, 1], tables[j, 2], cell, bits
            )
            moments[j, 0, i] += out_c[k]
            moments[j, 1, i] += out_c[k] * out_r[k]
            moments[j, 2, i] += out_c[k] * out_r[k] * out_r[k]
    return True


# ------------------------------------------------------------------------------------------------
# Range spectra
# ------------------------------------------------------------------------------------------------

DEFAULT_RANGE_SPANS: Final[Mapping[str, tuple[float, float]]] = {
    "suspension_travel": (1e-6, 1.0),
    "sprung_displacement": (1e-6, 1.0),
    "sprung_acceleration": (1e-4, 1e3),
    "unsprung_acceleration": (1e-3, 1e4),
    "tyre_force": (1e-1, 1e6),
    "suspension_force": (1e-1, 1e6),
}
"""Range span ``(lower, upper)`` of each output's default bins, in the output's unit.

Wide on purpose: measured on the reference region's roads (20 km, every situation, 0–100 %
payload) and on rougher ones (S0 = 1.5e-3 m³, θ = 0.25, 40 km/h), the largest ranges are 0.37 m
of travel, 34 and 690 m/s² of body and wheel acceleration, 3.1e4 and 1.6e4 N of tyre and
suspension force: a decade or more below ``upper``. Ranges below ``lower`` (1e-5 to 1e-6 of
those) carry no damage worth binning; they are still counted, in the underflow bin.
"""


@dataclass(frozen=True)
class RangeBins:
    """Log-spaced rainflow range bins, fixed before a simulation and shared by its profiles.

    Attributes
    ----------
    lower : float
        Lowest edge, output unit (> 0).
    upper : float
        Range the bins must reach, output unit; the top edge is the first edge at or above it.
    per_decade : int
        Bins per decade (default 25).

    Notes
    -----
    Edges ``lower · 10**(k / per_decade)``, k = 0…`n_bins`. A spectrum has ``n_bins + 2``
    entries: index 0 is the underflow ``[0, lower)``, index ``i`` (1…n_bins) the bin
    ``[edges[i − 1], edges[i])``, index ``n_bins + 1`` the overflow ``[edges[-1], ∞)``; that is,
    a range ``r`` goes to ``numpy.searchsorted(edges, r, "right")`` (`index`).

    The kernel bins without a logarithm (see ``_range_bin``): it cuts the float64 line into cells
    by exponent and the top ``k`` mantissa bits, ``k`` the smallest with ``2**−k`` at most half
    a bin's relative width, so no cell holds two edges; `_lookup` tabulates each cell's bin.
    """

    lower: float
    upper: float
    per_decade: int = 25

    def __post_init__(self) -> None:
        lower, upper = float(self.lower), float(self.upper)
        # 1e-300: the bit trick needs normal floats; 1e300: room for the top edge
        if not (1e-300 <= lower < upper <= 1e300):
            raise ValueError(
                f"range bins: need 1e-300 <= lower < upper <= 1e300, got {self.lower!r}, "
                f"{self.upper!r}"
            )
        if isinstance(self.per_decade, bool) or not isinstance(self.per_decade, int):
            raise ValueError(f"range bins: per_decade must be an integer, got {self.per_decade!r}")
        if not 1 <= self.per_decade <= 1000:
            raise ValueError(f"range bins: per_decade must be 1 to 1000, got {self.per_decade}")
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)

    @cached_property
    def n_bins(self) -> int:
        """Number of regular bins (the spectrum adds an underflow and an overflow entry)."""
        # the 1e-9 keeps a span of exactly whole decades from gaining a bin by rounding
        return max(1, math.ceil(self.per_decade * math.log10(self.upper / self.lower) - 1e-9))

    @cached_property
    def edges(self) -> FloatArray:
        """Bin edges, shape (n_bins + 1,), output unit (read-only)."""
        e = self.lower * 10.0 ** (np.arange(self.n_bins + 1) / self.per_decade)
        e.setflags(write=False)
        return e

    @cached_property
    def centres(self) -> FloatArray:
        """Geometric centre of each regular bin, shape (n_bins,), output unit (read-only)."""
        c = np.sqrt(self.edges[:-1] * self.edges[1:])
        c.setflags(write=False)
        return c

    def index(self, ranges: npt.ArrayLike) -> npt.NDArray[np.intp]:
        """Return the spectrum index of each range (0 underflow, n_bins + 1 overflow)."""
        return np.searchsorted(self.edges, np.asarray(ranges, dtype=np.float64), side="right")

    def spectrum(self, cycles: Cycles) -> RangeSpectrum:
        """Return the spectrum of given cycles (e.g. :func:`roadload.rainflow_cycles`).

        Counts add in the cycles' order, as the kernel adds them, so a spectrum of the same
        cycles is the kernel's to the last bit.
        """
        idx = self.index(cycles.ranges)
        moments = np.zeros((3, self.n_bins + 2))
        weighted = cycles.counts * cycles.ranges
        # np.add.at adds in index order, unbuffered: the kernel's sequence of additions
        np.add.at(moments[0], idx, cycles.counts)
        np.add.at(moments[1], idx, weighted)
        np.add.at(moments[2], idx, weighted * cycles.ranges)
        return RangeSpectrum(self, moments[0], moments[1], moments[2])

    @cached_property
    def _lookup(self) -> tuple[npt.NDArray[np.int64], int, int]:
        """Return ``(lut, key0, shift)`` for ``_range_bin`` (see Notes of the class)."""
        ratio = float(np.min(self.edges[1:] / self.edges[:-1]))
        k = 0
        while 2.0**-k > 0.5 * (ratio - 1.0):
            k += 1
        shift = 52 - k
        key0 = int(np.array(self.lower).view(np.int64)) >> shift
        key1 = int(np.array(self.edges[-1]).view(np.int64)) >> shift
        keys = np.arange(key0, key1 + 1, dtype=np.int64)
        smallest = np.maximum((keys << shift).view(np.float64), self.lower)
        lut = np.minimum(self.index(smallest), self.n_bins).astype(np.int64)
        return lut, key0, shift


def default_range_bins(output: str, per_decade: int = 25) -> RangeBins:
    """Return the default bins of an output (`DEFAULT_RANGE_SPANS`), ``per_decade`` a decade."""
    if output not in DEFAULT_RANGE_SPANS:
        raise ValueError(f"unknown output {output!r} (expected one of {', '.join(ALL_OUTPUTS)})")
    lower, upper = DEFAULT_RANGE_SPANS[output]
    return RangeBins(lower, upper, per_decade)


@dataclass(frozen=True)
class RangeSpectrum:
    """Rainflow range spectrum of one signal (or a weighted sum of several) on `RangeBins`.

    Attributes
    ----------
    bins : RangeBins
    counts : ndarray of float64, shape (bins.n_bins + 2,)
        Σ n per bin: cycle counts (a half cycle counts 0.5), underflow first, overflow last.
    range_sums : ndarray of float64, shape (bins.n_bins + 2,)
        Σ n·Δ per bin, output unit: with the counts, each bin's mean range.
    range_square_sums : ndarray of float64, shape (bins.n_bins + 2,)
        Σ n·Δ² per bin, (output unit)²: with the two others, the spread of ranges in each bin.

    Notes
    -----
    All three are sums over cycles, so spectra of several signals add, with any weights
    (`combine`), and the mean and spread per bin survive a usage weighting or a mileage
    extrapolation unchanged.
    """

    bins: RangeBins
    counts: FloatArray
    range_sums: FloatArray
    range_square_sums: FloatArray

    def __post_init__(self) -> None:
        shape = (self.bins.n_bins + 2,)
        for name in ("counts", "range_sums", "range_square_sums"):
            value = np.array(getattr(self, name), dtype=np.float64)
            if value.shape != shape:
                raise ValueError(f"range spectrum: {name} must have shape {shape}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def overflow(self) -> float:
        """Count of cycles at or above the top edge (then `damage` leans on their mean)."""
        return float(self.counts[-1])

    def damage(self, beta: float, *, method: Literal["mean", "centre"] = "mean") -> float:
        """Return the pseudo-damage ``Σ nᵢ Δᵢ^β`` estimated from the spectrum alone.

        Parameters
        ----------
        beta : float
            Basquin exponent β ≥ 0.
        method : {"mean", "centre"}
            ``"centre"``: every cycle of a regular bin at the bin's geometric centre, from the
            counts alone. ``"mean"`` (default): from each bin's mean range and spread (Notes).
            The underflow and overflow entries, which have no centre, always use ``"mean"``.

        Returns
        -------
        float
            In (output unit)^β.

        Notes
        -----
        With the centre, every cycle is moved to it: up to ``10**(β / (2·per_decade))`` in
        ratio for one dominant cycle (+20 %/−17 % at β = 9, 25 a decade), and biased by
        ``x / sinh(x)``, ``x = β ln10 / (2·per_decade)``, for ranges spread evenly in log (−1.3 %
        at β = 6 and −2.8 % at β = 9 for 25 a decade; −7.6 % at β = 6 for 10 a decade).

        With the mean ``m = Σn·Δ / Σn`` and variance ``v = Σn·Δ² / Σn − m²`` of a bin's ranges,
        ``Σ n Δ^β ≈ Σn · m^β (1 + β(β − 1)/2 · v/m²)``, the expansion of ``Δ^β`` about ``m`` to
        second order; the third-order term is ``β(β − 1)(β − 2)/6 · E[(Δ − m)³]/m³``, below
        1e-4 relative for ranges within one bin at β = 9 and 25 a decade. It is exact for
        β = 0, 1 and 2 and for a bin holding one range, and it does not depend on the
        weights the spectrum was combined with.
        """
        b = float(beta)
        if not math.isfinite(b) or b < 0.0:
            raise ValueError(f"beta must be a finite number >= 0, got {beta!r}")
        if method not in ("mean", "centre"):
            raise ValueError(f"method must be 'mean' or 'centre', got {method!r}")
        c = self.counts
        used = c > 0.0
        safe = np.where(used, c, 1.0)
        mean = np.where(used, self.range_sums / safe, 0.0)
        # v/m² from the moments; rounding can leave a tiny negative for a single range
        with np.errstate(invalid="ignore", divide="ignore"):
            rel_var = np.where(mean > 0.0, self.range_square_sums / safe / (mean * mean) - 1.0, 0.0)
        terms = c * mean**b * (1.0 + 0.5 * b * (b - 1.0) * np.maximum(rel_var, 0.0))
        if method == "centre":
            inner = slice(1, self.bins.n_bins + 1)
            terms[inner] = c[inner] * self.bins.centres**b
        return float(np.sum(terms))

    def exceedance(self) -> tuple[FloatArray, FloatArray]:
        """Return the cumulative range-exceedance spectrum.

        Returns
        -------
        levels : ndarray, shape (n_bins + 1,)
            The bin edges, output unit.
        counts : ndarray, shape (n_bins + 1,)
            Cycles with a range at or above each level (half cycles 0.5).
        """
        above = np.cumsum(self.counts[::-1])[::-1]
        return self.bins.edges.copy(), above[1:].copy()

    @staticmethod
    def combine(spectra: Sequence[RangeSpectrum], weights: npt.ArrayLike) -> RangeSpectrum:
        """Return ``Σ wₖ · spectrumₖ`` (e.g. a customer's usage-weighted, mileage-scaled sum).

        All spectra must share their bins; the weights are finite and ≥ 0.
        """
        w = np.asarray(weights, dtype=np.float64)
        if not spectra or w.shape != (len(spectra),) or not np.all(np.isfinite(w) & (w >= 0)):
            raise ValueError("combine: one finite weight >= 0 per spectrum, at least one")
        bins = spectra[0].bins
        if any(sp.bins != bins for sp in spectra):
            raise ValueError("combine: the spectra have different bins")
        moments = np.zeros((3, bins.n_bins + 2))
        for wk, sp in zip(w, spectra, strict=True):
            moments[0] += wk * sp.counts
            moments[1] += wk * sp.range_sums
            moments[2] += wk * sp.range_square_sums
        return RangeSpectrum(bins, moments[0], moments[1], moments[2])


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
    model: DiscreteModel,
    u: HeightArray,
    beta: float,
    outputs: Sequence[str],
    spectra: Sequence[RangeBins] | None = None,
) -> tuple[FloatArray, list[RangeSpectrum]]:
    """Return what the separate path gives: simulate into memory, count each output.

    With ``spectra``, each output's cycles (:func:`roadload.rainflow_cycles`) are binned too.
    """
    y = simulate_discrete(model, u.astype(np.float64), outputs=outputs)
    damage = np.array([pseudo_damage(y[:, k], beta) for k in range(y.shape[1])])
    if spectra is None:
        return damage, []
    return damage, [bins.spectrum(rainflow_cycles(y[:, k])) for k, bins in enumerate(spectra)]


def _spectra_tables(
    spectra: Sequence[RangeBins], m: int
) -> tuple[FloatArray, npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """Pack the bins of ``m`` outputs into the kernel's row-per-output arrays (see its Notes)."""
    if len(spectra) != m or not all(isinstance(b, RangeBins) for b in spectra):
        raise ValueError(f"spectra: give one RangeBins per output ({m}), got {spectra!r}")
    width = max(b.n_bins for b in spectra) + 2
    cells = max(b._lookup[0].size for b in spectra)
    edges = np.full((m, width - 1), np.inf)  # padding above each top edge is never read
    lut = np.zeros((m, cells), dtype=np.int64)
    tables = np.zeros((m, 3), dtype=np.int64)
    for j, bins in enumerate(spectra):
        table, key0, shift = bins._lookup
        edges[j, : bins.n_bins + 1] = bins.edges
        lut[j, : table.size] = table
        tables[j] = (key0, shift, bins.n_bins)
    return edges, lut, tables, np.zeros((m, 3, width))


@overload
def simulate_damage(
    model: DiscreteModel,
    u: npt.ArrayLike,
    beta: float,
    *,
    outputs: Sequence[str],
    spectra: None = None,
) -> FloatArray: ...


@overload
def simulate_damage(
    model: DiscreteModel,
    u: npt.ArrayLike,
    beta: float,
    *,
    outputs: Sequence[str],
    spectra: Sequence[RangeBins],
) -> tuple[FloatArray, list[RangeSpectrum]]: ...


def simulate_damage(
    model: DiscreteModel,
    u: npt.ArrayLike,
    beta: float,
    *,
    outputs: Sequence[str],
    spectra: Sequence[RangeBins] | None = None,
) -> FloatArray | tuple[FloatArray, list[RangeSpectrum]]:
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
        Names from ``ALL_OUTPUTS`` (``roadload._quarter_car``): the four `roadload.OUTPUTS` and
        the forces ``tyre_force``, ``suspension_force`` (these need a model from `discretize`),
        in the order wanted.
    spectra : sequence of RangeBins, optional
        One set of range bins per output (e.g. `default_range_bins`): also count each output's
        rainflow cycles on them, in the same pass.

    Returns
    -------
    damage : numpy.ndarray of float64, shape (len(outputs),)
        Pseudo-damage ``Σ nᵢ · Δᵢ^β`` of each output, in (output unit)^β: (m/s²)^β for the
        accelerations, m^β for the displacements, N^β for the forces; 0.0 each for a single
        sample. Alone when ``spectra`` is None, else the first of a pair with:
    spectra : list of RangeSpectrum
        Per output, the count, Σ range and Σ range² of its cycles per bin: those of
        ``bins.spectrum(rainflow_cycles(y))`` to the last bit.

    Raises
    ------
    ValueError
        As the separate path raises: empty, non-1-D or non-finite heights, unknown or duplicate
        output names, a negative or non-finite β, or an output that overflows; also spectra
        that are not one `RangeBins` per output.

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
    generator's. The damage is the same with or without spectra; binning costs a table look-up
    and one comparison per cycle (see ``_range_bin``), no logarithm.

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
    if spectra is not None:
        spectra = list(spectra)
        edges, lut, tables, moments = _spectra_tables(spectra, m)
    u_ref = float(uu[0])
    # C T (or C), D and the DC gain of the outputs, as simulate_discrete forms them.
    cm, dm, dc = _kernel_rows(model, rows)
    y_ref = np.zeros(dm.size)
    with np.errstate(over="ignore", invalid="ignore"):
        y_ref[:m] = dc[:m] * u_ref
    ok = False
    damage = np.zeros(m)
    # Fewer than two samples, or a start the kernel does not vouch for (also False for NaN):
    # the separate path.
    if uu.size >= 2 and np.all(np.abs(y_ref) < _SAFE_MAGNITUDE):
        modal = model._modal
        if modal is not None:
            args = (
                True, modal.blocks, _NO_PHI, modal.beta, cm, dm, m, heights, u_ref, y_ref,
                _state_bound(cm, dm), code, b, damage,
            )  # fmt: skip
        else:
            args = (
                False, _NO_BLOCKS, model.phi, model.gamma, cm, dm, m, heights, u_ref, y_ref,
                _state_bound(cm, dm), code, b, damage,
            )  # fmt: skip
        if spectra is None:
            ok = _damage_kernel(*args)
        else:
            ok = _damage_spectra_kernel(*args, edges, lut, tables, moments)
    if not ok:
        damage, found = _separate(model, uu, b, outputs, spectra)
        return damage if spectra is None else (damage, found)
    if spectra is None:
        return damage
    return damage, [
        RangeSpectrum(bins, *moments[j, :, : bins.n_bins + 2]) for j, bins in enumerate(spectra)
    ]
