"""Rainflow counting and pseudo-damage (roadload._rainflow).

Three kinds of evidence, as pyLife tests its rainflow code:

* hand-built signals worked by hand (the ASTM E1049-85 example, plateaus, two samples, edges);
* properties checked by hypothesis against the peers installed with the test extra: the
  ``rainflow`` package (the reference: same reversal and stack rules) and ``fatpack`` (4-point
  algorithm), and chunking invariance of the streaming counter;
* a saved reference result (``data/rainflow_reference.json``), guarding against regressions even
  if the peer packages change.
"""

from __future__ import annotations

import itertools
import json
import math
import sys
from fractions import Fraction
from pathlib import Path
from typing import Any

import fatpack
import numpy as np
import pytest
import rainflow
from hypothesis import example, given, settings
from hypothesis import strategies as st

from roadload._rainflow import (
    Cycles,
    RainflowCounter,
    cycles_matrix,
    pseudo_damage,
    rainflow_cycles,
    rainflow_matrix,
    turning_points,
)

DATA = Path(__file__).parent / "data" / "rainflow_reference.json"

BETAS = [0.0, 1.0, 2.0, 3.0, 3.5, 4.7, 6.0, 8.0]
"""Integer (squaring path), half-integer (squaring + sqrt path) and general (pow path) exponents."""

# ------------------------------------------------------------------------------------------------
# Reference helpers
# ------------------------------------------------------------------------------------------------


def ref_cycles(x: np.ndarray) -> list[tuple[float, float, float]]:
    """(range, mean, count) from the ``rainflow`` package, with our documented 2-sample rule.

    ``rainflow.reversals`` drops the last point of a two-sample signal (it yields the first sample
    only), so the package counts no cycle there; roadload counts the half cycle ASTM E1049-85
    gives (see ``turning_points``' docstring and ``test_two_samples_are_a_half_cycle``).
    """
    if len(x) == 2:
        a, b = float(x[0]), float(x[1])
        return [(abs(a - b), 0.5 * (a + b), 0.5)]
    return [(r, m, c) for r, m, c, _, _ in rainflow.extract_cycles(x)]


def ref_damage(x: np.ndarray, beta: float) -> float:
    """Σ count·range**beta over ``rainflow.count_cycles`` (the expression the brief benchmarks)."""
    if len(x) == 2:
        return float(0.5 * abs(float(x[1]) - float(x[0])) ** beta)
    return float(sum(count * rng**beta for rng, count in rainflow.count_cycles(x)))


def assert_cycles_equal(got: Cycles, expected: list[tuple[float, float, float]]) -> None:
    exp = np.array(expected, dtype=float).reshape(-1, 3)
    # Same float operations in the same order as the reference: exact equality, order included.
    np.testing.assert_array_equal(got.ranges, exp[:, 0])
    np.testing.assert_array_equal(got.means, exp[:, 1])
    np.testing.assert_array_equal(got.counts, exp[:, 2])


def close(a: float, b: float) -> bool:
    # abs_tol: only for signals whose every range is ~1e-40 or less (Δ^β underflows differently
    # in pow and in repeated squaring); nothing physical lives there.
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-200)


# ------------------------------------------------------------------------------------------------
# Strategies
# ------------------------------------------------------------------------------------------------

# No magnitudes below 1e-100 but zero: the product of two slopes of such samples can underflow
# to 0, where both implementations see no reversal and the sequence they keep is not alternating
# (and fatpack, fed such a sequence with ties, counts differently). That edge has its own tests
# (test_turning_points_underflow_as_reference and the explicit example below); left to chance,
# hypothesis found it once in a few CI runs.
sane_floats = st.floats(
    min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False
).filter(lambda v: v == 0.0 or abs(v) >= 1e-100)
# Few distinct levels: many plateaus (equal neighbours) and tied ranges.
tie_ints = st.integers(min_value=-3, max_value=3).map(float)
milli = st.integers(min_value=-2000, max_value=2000).map(lambda k: k / 1000.0)

signals = st.one_of(
    st.lists(sane_floats, max_size=60),
    st.lists(tie_ints, max_size=60),
    st.lists(milli, max_size=60),
    st.lists(st.one_of(sane_floats, tie_ints), max_size=5),  # short signals, 0–5 samples
).map(lambda v: np.array(v, dtype=float))

PROPERTY = settings(max_examples=300, deadline=None)


# ------------------------------------------------------------------------------------------------
# ASTM E1049-85 worked example
# ------------------------------------------------------------------------------------------------

# ASTM E1049-85 (2011), §5.4.4 "Rainflow Counting": the standard's example load history, peaks and
# valleys A..I in load units.
ASTM_HISTORY = [-2.0, 1.0, -3.0, 5.0, -1.0, 3.0, -4.0, 4.0, -2.0]
#                 A    B     C    D     E    F     G    H     I

# Worked by hand with the standard's three-point rules (X = newest range, Y = previous range):
#   A B C : X=|C-B|=4 ≥ Y=|B-A|=3, Y holds the start A → half cycle A-B (range 3, mean -0.5)
#   B C D : X=8 ≥ Y=4, Y holds the start B        → half cycle B-C (range 4, mean -1)
#   C D E : X=6 < Y=8 → read; C D E F: X=4 < Y=6 → read
#   ..E F G: X=|G-F|=7 ≥ Y=|F-E|=4, 4 points       → full cycle E-F (range 4, mean 1)
#   C D G : X=9 ≥ Y=8, Y holds the start C        → half cycle C-D (range 8, mean 1)
#   D G H : X=8 < Y=9 → read; D G H I: X=6 < Y=8 → end of data
#   residue D-G, G-H, H-I → half cycles (9, 0.5), (8, 0), (6, 1)
ASTM_CYCLES_IN_ORDER = [
    (3.0, -0.5, 0.5),  # A-B
    (4.0, -1.0, 0.5),  # B-C
    (4.0, 1.0, 1.0),  # E-F
    (8.0, 1.0, 0.5),  # C-D
    (9.0, 0.5, 0.5),  # D-G
    (8.0, 0.0, 0.5),  # G-H
    (6.0, 1.0, 0.5),  # H-I
]
# The standard's result table for this history: range → cycle count.
ASTM_TABLE = {10: 0.0, 9: 0.5, 8: 1.0, 7: 0.0, 6: 0.5, 5: 0.0, 4: 1.5, 3: 0.5, 2: 0.0, 1: 0.0}


def test_astm_e1049_example_cycles() -> None:
    assert_cycles_equal(rainflow_cycles(ASTM_HISTORY), ASTM_CYCLES_IN_ORDER)


def test_astm_e1049_example_table() -> None:
    c = rainflow_cycles(ASTM_HISTORY)
    for rng, count in ASTM_TABLE.items():
        assert c.counts[c.ranges == rng].sum() == count, rng
    assert c.total == sum(ASTM_TABLE.values()) == 4.0


def test_astm_e1049_example_damage() -> None:
    # Σ n·Δ^β from the table: 0.5·9^β + 1.0·8^β + 0.5·6^β + 1.5·4^β + 0.5·3^β.
    for beta in BETAS:
        expected = sum(n * r**beta for r, n in ASTM_TABLE.items())
        assert pseudo_damage(ASTM_HISTORY, beta) == pytest.approx(expected, rel=1e-14)
    assert pseudo_damage(ASTM_HISTORY, 1.0) == 23.0


def test_astm_e1049_example_matrix() -> None:
    # Range bins of width 1 centred on integers 1..10 (edges 0.5, 1.5, …), one mean bin.
    m = rainflow_matrix(ASTM_HISTORY, np.arange(0.5, 11.0), [-5.0, 5.0])
    np.testing.assert_array_equal(m[:, 0], [ASTM_TABLE[r] for r in range(1, 11)])


# ------------------------------------------------------------------------------------------------
# Turning points
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("signal", "expected"),
    [
        ([], []),
        ([1.0], [1.0]),
        ([0.0, 1.0], [0.0, 1.0]),  # both kept (rainflow.reversals keeps only the first)
        ([1.0, 1.0], [1.0, 1.0]),
        ([1.0, 1.0, 1.0], [1.0, 1.0]),  # constant: first and last sample
        ([0.0, 1.0, 2.0, 3.0], [0.0, 3.0]),  # monotonic: no interior reversal
        ([0.0, 1.0, 1.0, 2.0], [0.0, 2.0]),  # a plateau on a slope is no reversal
        ([0.0, 1.0, 1.0, 1.0, 0.0], [0.0, 1.0, 0.0]),  # a plateau at a peak counts once
        ([0.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0]),  # a plateau at the start
        ([0.0, 2.0, 1.0, 1.0], [0.0, 2.0, 1.0]),  # a plateau at the end
        ([3.0, -1.0, -1.0, 2.0, 5.0, 4.0], [3.0, -1.0, 5.0, 4.0]),
    ],
)
def test_turning_points_by_hand(signal: list[float], expected: list[float]) -> None:
    np.testing.assert_array_equal(turning_points(signal), expected)


@PROPERTY
@given(signals)
@example(np.array([1.0, 0.0, 2.2250738585072014e-308, -3.17195085e-119]))
def test_turning_points_match_rainflow_reversals(x: np.ndarray) -> None:
    got = turning_points(x)
    if len(x) == 2:
        np.testing.assert_array_equal(got, x)
    elif len(x) >= 3:
        np.testing.assert_array_equal(got, [v for _, v in rainflow.reversals(x)])
    else:
        np.testing.assert_array_equal(got, x)
    # Alternating: every interior point is a strict peak or valley, unless two slopes of the
    # input are so tiny that their product underflows: then the reference sees no reversal at
    # that sample (see test_turning_points_underflow_as_reference) and the kept neighbours may
    # continue in one direction. The underflow is a property of the input's slopes, not of the
    # kept points' (x = [1, 0, 2.2e-308, -3.2e-119] keeps [1, 0, -3.2e-119]).
    dx = np.diff(x)
    dx = dx[dx != 0]
    underflow = bool((dx[:-1] * dx[1:] == 0).any()) if dx.size >= 2 else False
    d = np.diff(got)
    if got.size >= 3 and not underflow:
        assert (d[:-1] * d[1:] < 0).all()


def test_turning_points_underflow_as_reference() -> None:
    # 1e-308 · -1e-308 underflows to -0.0: the reference's product test sees no reversal at the
    # tiny peak, and neither does roadload (kept so that it matches the reference exactly).
    x = np.array([0.0, 1.1e-308, 0.0, 1.0])
    assert [v for _, v in rainflow.reversals(x)] == [0.0, 0.0, 1.0]
    np.testing.assert_array_equal(turning_points(x), [0.0, 0.0, 1.0])


def test_turning_points_long_signal() -> None:
    x = np.random.default_rng(1).standard_normal(20_000)
    np.testing.assert_array_equal(turning_points(x), [v for _, v in rainflow.reversals(x)])


# ------------------------------------------------------------------------------------------------
# Equality with the rainflow package
# ------------------------------------------------------------------------------------------------


@PROPERTY
@given(signals)
def test_cycles_match_rainflow_extract_cycles(x: np.ndarray) -> None:
    assert_cycles_equal(rainflow_cycles(x), ref_cycles(x))


@PROPERTY
@given(signals, st.sampled_from(BETAS))
def test_damage_matches_rainflow_count_cycles(x: np.ndarray, beta: float) -> None:
    assert close(pseudo_damage(x, beta), ref_damage(x, beta))


@settings(max_examples=60, deadline=None)
@given(st.floats(min_value=0.0, max_value=10.0, allow_nan=False))
def test_damage_matches_reference_for_any_beta(beta: float) -> None:
    x = np.random.default_rng(3).standard_normal(300) * 4.0
    assert close(pseudo_damage(x, beta), ref_damage(x, beta))


@pytest.mark.parametrize("seed", [0, 1])
def test_long_random_signal_matches_reference(seed: int) -> None:
    x = np.random.default_rng(seed).standard_normal(30_000) * 3.0
    assert_cycles_equal(rainflow_cycles(x), ref_cycles(x))
    for beta in (3.5, 6.0):
        assert close(pseudo_damage(x, beta), ref_damage(x, beta))


def test_short_signals() -> None:
    assert pseudo_damage([], 6.0) == 0.0
    assert pseudo_damage([3.0], 6.0) == 0.0
    assert len(rainflow_cycles([])) == 0
    assert len(rainflow_cycles([3.0])) == 0


def test_two_samples_are_a_half_cycle() -> None:
    # The history 1 → 3 is one half cycle of range 2 (ASTM E1049-85), as it is inside any signal.
    # The rainflow package yielded no cycle for two samples before 3.3 and yields this half cycle
    # from 3.3 on; whichever it yields, a cycle it does count is ours too.
    assert_cycles_equal(rainflow_cycles([1.0, 3.0]), [(2.0, 2.0, 0.5)])
    reference = [(r, m, c) for r, m, c, _, _ in rainflow.extract_cycles([1.0, 3.0])]
    if reference:
        assert_cycles_equal(rainflow_cycles([1.0, 3.0]), reference)
    assert pseudo_damage([1.0, 3.0], 3.0) == 0.5 * 8.0
    # Consistent with three samples, where the reference does count it.
    assert pseudo_damage([1.0, 2.0, 3.0], 3.0) == ref_damage(np.array([1.0, 2.0, 3.0]), 3.0)


def test_constant_signal_gives_a_zero_range_half_cycle() -> None:
    x = np.full(10, 2.5)
    assert_cycles_equal(rainflow_cycles(x), [(0.0, 2.5, 0.5)])  # as rainflow.extract_cycles
    assert_cycles_equal(rainflow_cycles(x), ref_cycles(x))
    assert pseudo_damage(x, 6.0) == 0.0
    assert pseudo_damage(x, 0.0) == 0.5  # β = 0 counts cycles, as the reference (0**0 == 1)


def test_large_ranges_stay_exact_in_float64() -> None:
    # Δ^6 up to ~1e20 (ranges of 2000): compare with exact rational arithmetic.
    x = np.array([0.0, 2000.0, -150.0, 1750.0, -3.0, 1999.0, 7.0, -1000.0])
    exact = sum(
        Fraction(c) * Fraction(r) ** 6 for r, _, c in ref_cycles(x)
    )  # ranges are exact in float64
    assert pseudo_damage(x, 6.0) == pytest.approx(float(exact), rel=1e-15)
    assert float(exact) > 1e20


def test_integer_and_half_integer_fast_paths_agree_with_pow() -> None:
    x = np.random.default_rng(7).standard_normal(5_000) * 2.0
    c = rainflow_cycles(x)
    for beta in (2.0, 3.0, 3.5, 6.0, 7.5, 12.0):
        via_pow = float(np.sum(c.counts * np.power(c.ranges, beta)))
        assert pseudo_damage(x, beta) == pytest.approx(via_pow, rel=1e-13)


# ------------------------------------------------------------------------------------------------
# Streaming counter
# ------------------------------------------------------------------------------------------------


@st.composite
def split_signals(draw: st.DrawFn) -> tuple[np.ndarray, list[int]]:
    x = draw(signals)
    cuts = draw(st.lists(st.integers(min_value=0, max_value=len(x)), max_size=8))
    return x, sorted(cuts)


@PROPERTY
@given(split_signals(), st.sampled_from(BETAS))
def test_streaming_equals_whole_signal(case: tuple[np.ndarray, list[int]], beta: float) -> None:
    x, cuts = case
    counter = RainflowCounter()
    for chunk in np.split(x, cuts):  # repeated cuts give empty chunks, also allowed
        counter.feed(chunk)
    whole = rainflow_cycles(x)
    got = counter.cycles()
    np.testing.assert_array_equal(got.ranges, whole.ranges)
    np.testing.assert_array_equal(got.means, whole.means)
    np.testing.assert_array_equal(got.counts, whole.counts)
    # Bit for bit: same terms, summed in the same order as the fused one-shot kernel.
    assert counter.pseudo_damage(beta) == pseudo_damage(x, beta)
    assert counter.n_samples == len(x)


@PROPERTY
@given(split_signals())
def test_queries_do_not_disturb_the_stream(case: tuple[np.ndarray, list[int]]) -> None:
    x, cuts = case
    counter = RainflowCounter()
    bounds = [0, *cuts, len(x)]
    for a, b in itertools.pairwise(bounds):
        counter.feed(x[a:b])
        # A query counts the residue as if the signal ended here …
        assert counter.pseudo_damage(6.0) == pseudo_damage(x[:b], 6.0)
        np.testing.assert_array_equal(counter.residue(), residue_of(x[:b]))
    # … and leaves the state alone.
    assert counter.pseudo_damage(6.0) == pseudo_damage(x, 6.0)


def residue_of(x: np.ndarray) -> np.ndarray:
    """The reference deque of ``rainflow.extract_cycles`` before its final flush (test oracle)."""
    if len(x) < 2:
        return x.copy()
    points: list[float] = []
    for v in turning_points(x):
        points.append(float(v))
        while len(points) >= 3:
            if abs(points[-1] - points[-2]) < abs(points[-2] - points[-3]):
                break
            if len(points) == 3:
                points.pop(0)
            else:
                del points[-3:-1]
    return np.array(points)


@pytest.mark.parametrize("chunk", [1, 3, 64, 5000])
@pytest.mark.parametrize("shape", ["diverging", "converging", "random"])
def test_streaming_stack_growth_and_compaction(chunk: int, shape: str) -> None:
    k = np.arange(3000, dtype=float)
    sign = np.where(k % 2 == 0, 1.0, -1.0)
    if shape == "diverging":  # the start point is dropped again and again: the stack compacts
        x = sign * k
    elif shape == "converging":  # nothing closes: the residue grows to the whole signal
        x = sign * (3000.0 - k)
    else:
        x = np.random.default_rng(4).standard_normal(3000)
    counter = RainflowCounter()
    for i in range(0, len(x), chunk):
        counter.feed(x[i : i + chunk])
    assert_cycles_equal(counter.cycles(), ref_cycles(x))
    assert counter.pseudo_damage(6.0) == pseudo_damage(x, 6.0)
    assert close(pseudo_damage(x, 6.0), ref_damage(x, 6.0))


def test_counter_doctest_example() -> None:
    counter = RainflowCounter()
    for chunk in ([-2.0, 1.0, -3.0], [5.0, -1.0, 3.0, -4.0], [4.0, -2.0]):
        counter.feed(chunk)
    assert counter.pseudo_damage(1.0) == 23.0
    np.testing.assert_array_equal(counter.residue(), [5.0, -4.0, 4.0, -2.0])  # D G H I


def test_counter_rejects_bad_chunk_and_stays_usable() -> None:
    counter = RainflowCounter()
    counter.feed([0.0, 2.0, -1.0])
    with pytest.raises(ValueError, match="non-finite"):
        counter.feed([3.0, np.nan, 1.0])
    with pytest.raises(ValueError, match="1-D"):
        counter.feed(np.zeros((2, 2)))
    counter.feed([3.0, -4.0])
    assert counter.pseudo_damage(6.0) == pseudo_damage([0.0, 2.0, -1.0, 3.0, -4.0], 6.0)


# ------------------------------------------------------------------------------------------------
# Input validation
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", [0, 1, 2, 4999])
def test_non_finite_samples_raise(bad: float, where: int) -> None:
    x = np.random.default_rng(0).standard_normal(5000)
    x[where] = bad
    for f in (lambda s: pseudo_damage(s, 6.0), rainflow_cycles, turning_points):
        with pytest.raises(ValueError, match=f"first at index {where}"):
            f(x)
    with pytest.raises(ValueError, match="non-finite"):
        pseudo_damage([bad], 6.0)


def test_bad_shapes_and_betas_raise() -> None:
    with pytest.raises(ValueError, match="1-D"):
        pseudo_damage(np.zeros((3, 2)), 6.0)
    with pytest.raises(ValueError, match="1-D"):
        turning_points(1.0)
    for beta in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="beta"):
            pseudo_damage([0.0, 1.0, 0.0], beta)


def test_accepts_lists_ints_and_non_contiguous_arrays() -> None:
    x = np.random.default_rng(2).standard_normal(1001)
    assert pseudo_damage(x[::2], 6.0) == pseudo_damage(np.ascontiguousarray(x[::2]), 6.0)
    assert pseudo_damage([0, 3, -1, 2], 2.0) == pseudo_damage([0.0, 3.0, -1.0, 2.0], 2.0)
    assert pseudo_damage(x.astype(np.float32), 6.0) == pseudo_damage(
        x.astype(np.float32).astype(np.float64), 6.0
    )


def test_cycles_are_read_only() -> None:
    c = rainflow_cycles(ASTM_HISTORY)
    with pytest.raises(ValueError):
        c.ranges[0] = 1.0
    own = np.array([1.0])
    Cycles(own, own, own)
    own[0] = 2.0  # the caller's array keeps its flags


# ------------------------------------------------------------------------------------------------
# Rainflow matrix
# ------------------------------------------------------------------------------------------------


def covering_edges(c: Cycles, n_range: int = 7, n_mean: int = 5) -> tuple[np.ndarray, np.ndarray]:
    r_hi = float(c.ranges.max()) if len(c) else 1.0
    m_lo = float(c.means.min()) if len(c) else -1.0
    m_hi = float(c.means.max()) if len(c) else 1.0
    if m_hi <= m_lo:
        m_lo, m_hi = m_lo - 1.0, m_hi + 1.0
    return np.linspace(0.0, max(r_hi, 1e-9), n_range + 1), np.linspace(m_lo, m_hi, n_mean + 1)


@PROPERTY
@given(signals, signals)
def test_matrix_totals_additivity_and_histogram2d(a: np.ndarray, b: np.ndarray) -> None:
    ca, cb = rainflow_cycles(a), rainflow_cycles(b)
    both = Cycles.concatenate([ca, cb])
    re, me = covering_edges(both)
    ma, mb = rainflow_matrix(a, re, me), rainflow_matrix(b, re, me)
    assert ma.shape == (len(re) - 1, len(me) - 1)
    # Every cycle lands in a bin: the matrix holds the total cycle count (halves as 0.5).
    assert ma.sum() == ca.total
    # Matrices of two signals on common edges add up to the matrix of both cycle lists.
    np.testing.assert_array_equal(ma + mb, cycles_matrix(both, re, me))
    # Same edge rule as numpy.histogram2d (half-open bins, the last one closed).
    hist, _, _ = np.histogram2d(both.ranges, both.means, bins=[re, me], weights=both.counts)
    np.testing.assert_array_equal(ma + mb, hist)


def test_matrix_edge_rule_by_hand() -> None:
    cyc = Cycles(
        ranges=np.array([0.0, 1.0, 1.5, 2.0, 2.0]),
        means=np.array([-1.0, 0.0, 0.0, 1.0, 0.5]),
        counts=np.array([0.5, 1.0, 1.0, 0.5, 1.0]),
    )
    m = cycles_matrix(cyc, [0.0, 1.0, 2.0], [-1.0, 0.0, 1.0])
    # range 0 (first edge) → bin 0; range 1 (interior edge) → bin 1 (bins are [e_i, e_i+1));
    # range 2 and mean 1 (last edges) → last bin (the last bin is closed).
    expected = np.array(
        [
            [0.5, 0.0],  # (0, -1)
            [0.0, 1.0 + 1.0 + 0.5 + 1.0],  # (1, 0), (1.5, 0), (2, 1), (2, 0.5)
        ]
    )
    np.testing.assert_array_equal(m, expected)


def test_matrix_outside_cycles_raise_by_default_or_are_dropped() -> None:
    x = np.array(ASTM_HISTORY)
    # Range 9 (D-G) lies beyond the last edge; the two ranges of 8 sit on it, hence inside.
    with pytest.raises(ValueError, match=r"1 cycle\(s\) \(count 0.5\) outside"):
        rainflow_matrix(x, [0.0, 4.0, 8.0], [-5.0, 5.0])
    m = rainflow_matrix(x, [0.0, 4.0, 8.5], [-5.0, 5.0], outside="drop")
    assert m.sum() == 4.0 - 0.5  # D-G (range 9, half cycle) dropped
    with pytest.raises(ValueError, match="outside"):
        rainflow_matrix(x, [0.0, 10.0], [0.0, 5.0])  # means -0.5 and -1 below the mean axis
    with pytest.raises(ValueError, match="outside must be"):
        rainflow_matrix(x, [0.0, 10.0], [-5.0, 5.0], outside="clip")  # type: ignore[arg-type]


@pytest.mark.parametrize("edges", [[1.0], [0.0, 0.0, 1.0], [1.0, 0.0], [0.0, np.nan], [[0.0, 1.0]]])
def test_matrix_rejects_bad_edges(edges: Any) -> None:
    with pytest.raises(ValueError, match="range_edges"):
        rainflow_matrix(ASTM_HISTORY, edges, [-5.0, 5.0])
    with pytest.raises(ValueError, match="mean_edges"):
        rainflow_matrix(ASTM_HISTORY, [0.0, 10.0], edges)


def test_counter_matrix_equals_one_shot() -> None:
    x = np.random.default_rng(9).standard_normal(2000)
    counter = RainflowCounter()
    for part in np.array_split(x, 7):
        counter.feed(part)
    re, me = np.linspace(0.0, 10.0, 21), np.linspace(-4.0, 4.0, 17)
    np.testing.assert_array_equal(counter.matrix(re, me), rainflow_matrix(x, re, me))


# ------------------------------------------------------------------------------------------------
# fatpack (4-point algorithm)
# ------------------------------------------------------------------------------------------------


def fatpack_damage(tp: np.ndarray, beta: float) -> float:
    closed, residue = fatpack.find_rainflow_cycles(tp)
    closed = np.asarray(closed).reshape(-1, 2)
    d_closed = float(np.sum(np.abs(closed[:, 0] - closed[:, 1]) ** beta))
    return d_closed + 0.5 * float(np.sum(np.abs(np.diff(residue)) ** beta))


def test_fatpack_on_a_fixed_signal() -> None:
    """fatpack's 4-point algorithm, given our exact turning points, finds the same cycles.

    Differences to know about (documented, not forced):

    * ``fatpack.find_reversals`` first quantises the signal into ``k`` load classes (64 by
      default), so its cycles are class midpoints: about 1 % off in β = 6 damage on this signal.
      Exact reversals are passed here instead.
    * fatpack returns the residue separately and leaves its counting to the caller (its docs
      close it by repeating the residue, which turns half cycles into full cycles and gives more
      damage). Counted as half cycles, as here, it equals the ASTM three-point residue.
    * On ties at the start of the residue the 4-point rule may count one full cycle where the
      three-point rule counts two half cycles of the same range; the damage is the same
      (see the hypothesis test below).
    """
    x = np.random.default_rng(11).standard_normal(10_000)
    tp = turning_points(x)
    closed, residue = fatpack.find_rainflow_cycles(tp)
    ours = rainflow_cycles(x)
    full = ours.counts == 1.0
    np.testing.assert_array_equal(
        np.sort(np.abs(closed[:, 0] - closed[:, 1])), np.sort(ours.ranges[full])
    )
    np.testing.assert_array_equal(np.sort(np.abs(np.diff(residue))), np.sort(ours.ranges[~full]))
    for beta in (3.0, 6.0):
        assert fatpack_damage(tp, beta) == pytest.approx(pseudo_damage(x, beta), rel=1e-12)
    # Quantised reversals (fatpack's default pipeline): close, not equal.
    rev, _ = fatpack.find_reversals(x, k=64)
    assert fatpack_damage(rev, 6.0) == pytest.approx(pseudo_damage(x, 6.0), rel=0.05)


@settings(max_examples=150, deadline=None)
@given(signals.filter(lambda x: len(x) >= 2), st.sampled_from([1.0, 3.5, 6.0]))
def test_fatpack_damage_with_ties(x: np.ndarray, beta: float) -> None:
    assert close(fatpack_damage(turning_points(x), beta), pseudo_damage(x, beta))


# ------------------------------------------------------------------------------------------------
# Saved reference result
# ------------------------------------------------------------------------------------------------


def reference_payload() -> dict[str, Any]:
    """Build the saved reference from the ``rainflow`` package (run this file to regenerate)."""
    rng = np.random.default_rng(20150101)
    # A band-limited random signal with plateaus (rounded to 0.01), like a sampled acceleration.
    x = np.round(np.convolve(rng.standard_normal(620), np.ones(5) / 5.0, mode="valid"), 2)
    return {
        "provenance": (
            "rainflow package "
            + rainflow.__version__
            + ": extract_cycles and Σ count·range**beta over count_cycles; "
            "regenerate with `python tests/core/test_rainflow.py --regenerate`"
        ),
        "signal": x.tolist(),
        "cycles": [[r, m, c] for r, m, c in ref_cycles(x)],
        "damage": {str(b): ref_damage(x, b) for b in (3.0, 3.5, 6.0)},
    }


def test_saved_reference_result() -> None:
    ref = json.loads(DATA.read_text())
    x = np.array(ref["signal"])
    assert_cycles_equal(rainflow_cycles(x), [tuple(c) for c in ref["cycles"]])
    for beta, d in ref["damage"].items():
        assert close(pseudo_damage(x, float(beta)), d)


if __name__ == "__main__" and "--regenerate" in sys.argv:
    DATA.parent.mkdir(exist_ok=True)
    DATA.write_text(json.dumps(reference_payload(), indent=1) + "\n")
    print(f"wrote {DATA}")
