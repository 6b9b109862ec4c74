"""The schedule solver (roadload._schedule_solver): laps that match a target in log damage."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from roadload._schedule_solver import (
    ScheduleError,
    log_error,
    solve_repetitions,
    whole_laps,
)


def _problem(seed: int, events: int, quantities: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # Damages of very different magnitudes per quantity, as criteria at β = 3, 6, 9 are.
    return rng.lognormal(0.0, 1.0, (events, quantities)) * 10.0 ** rng.integers(-3, 9, quantities)


@pytest.mark.parametrize("seed", range(5))
def test_a_reachable_target_is_recovered(seed):
    a = _problem(seed, 4, 6)
    laps = np.array([120.0, 0.0, 37.0, 8.0])
    target = laps @ a
    r = solve_repetitions(target, a)
    # The relative damage errors, to the solver's tolerances (1e-12 on the log residuals).
    np.testing.assert_allclose(r @ a, target, rtol=1e-8)
    assert np.all(r >= 0)
    whole = whole_laps(r, target, a)
    np.testing.assert_array_equal(whole, laps.astype(np.int64))
    assert log_error(whole, target, a) == pytest.approx(0.0, abs=1e-20)


def test_an_unreachable_target_is_the_log_least_squares_optimum():
    # One event, two quantities: r a = T can hold in one of them only; the log optimum is the
    # geometric compromise r* = sqrt(T1 T2 / (a1 a2)), each quantity off by the same ratio.
    a = np.array([[2.0, 50.0]])
    target = np.array([100.0, 100.0])
    r = solve_repetitions(target, a)
    assert r[0] == pytest.approx(np.sqrt(100.0 * 100.0 / (2.0 * 50.0)), rel=1e-9)
    achieved = r @ a
    assert achieved[0] / target[0] == pytest.approx(target[1] / achieved[1], rel=1e-9)


def test_weights_decide_the_compromise():
    a = np.array([[2.0, 50.0]])
    target = np.array([100.0, 100.0])
    # All weight on the first quantity: it is matched exactly.
    r = solve_repetitions(target, a, weights=[1.0, 0.0])
    assert r[0] * 2.0 == pytest.approx(100.0, rel=1e-9)
    # Weighted log optimum of one event: log r = Σ w (log T − log a) / Σ w.
    w = np.array([3.0, 1.0])
    r = solve_repetitions(target, a, weights=w)
    expected = np.exp(np.sum(w * (np.log(target) - np.log(a[0]))) / w.sum())
    assert r[0] == pytest.approx(expected, rel=1e-9)


def test_laps_never_go_negative_when_an_event_overshoots():
    # Event 1 adds to quantity 1 only what event 0 already gives too much of: its laps stay 0.
    a = np.array([[1.0, 1.0], [0.0, 5.0]])
    target = np.array([10.0, 10.0])
    r = solve_repetitions(target, a)
    assert np.all(r >= 0)
    assert r[1] == pytest.approx(0.0, abs=1e-6)
    assert r[0] == pytest.approx(10.0, rel=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_whole_laps_are_no_worse_than_rounding_and_locally_optimal(seed):
    a = _problem(100 + seed, 3, 5)
    target = np.array([7.3, 0.4, 12.8]) @ a * np.random.default_rng(seed).lognormal(0, 0.3, 5)
    r = solve_repetitions(target, a)
    whole = whole_laps(r, target, a)
    rounded = np.rint(r).astype(np.int64)
    if np.all(rounded @ a > 0):
        assert log_error(whole, target, a) <= log_error(rounded, target, a)
    # No single-lap move improves it (what the improvement loop guarantees).
    best = log_error(whole, target, a)
    for e, step in itertools.product(range(3), (-1, 1)):
        moved = whole.copy()
        moved[e] += step
        if moved[e] >= 0:
            assert log_error(moved, target, a) >= best


@pytest.mark.parametrize(
    ("target", "per_lap", "words"),
    [
        ([1.0, 2.0], [[1.0, 0.0]], "no event causes any damage in quantity 1"),
        ([1.0, -2.0], [[1.0, 1.0]], "positive finite"),
        ([1.0, 2.0], [[1.0, np.nan]], "non-negative finite"),
        ([1.0, 2.0], [[1.0, 1.0, 1.0]], "columns"),
        ([], [[1.0]], "non-empty"),
    ],
)
def test_bad_inputs_are_refused(target, per_lap, words):
    with pytest.raises(ScheduleError, match=words):
        solve_repetitions(target, per_lap)
