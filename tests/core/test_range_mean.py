"""A virtual customer's range × mean rainflow matrix, recomputed on demand (issue 14, item 2).

Checked against what the campaign itself stored while it simulated (the customer's range
spectrum and damage, from the fused kernel) and against the `rainflow` package's count of the
regenerated responses, on a tiny campaign (N = 2, L = 0.5 km).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import rainflow

from roadload._campaign import regenerate_road
from roadload._datasets import reference_region
from roadload._fused import RangeSpectrum
from roadload._quarter_car import DEFAULT_VEHICLE, OUTPUT_UNITS, discretize, simulate_discrete
from roadload._range_mean import (
    MATRIX_MEAN_BINS,
    MATRIX_RANGE_PER_DECADE,
    RangeMeanMatrix,
    customer_range_mean,
    matrix_range_edges,
)
from roadload._result import CampaignResult, ResultError, run_campaign
from roadload._settings import CampaignSettings
from roadload._situations import SITUATIONS

A = reference_region("A")
CRITERIA = ("sprung_acceleration", "unsprung_acceleration", "tyre_force")
SETTINGS = CampaignSettings(
    simulations_per_situation=2,
    profile_length_km=0.5,
    virtual_customers=50,
    bootstrap_replicates=20,
    criteria=CRITERIA,
)
SEED = 3
# The matrix and the customer's spectrum weight the same cycle counts (whole and half cycles,
# exact in float64) by the same usage shares and mileage factor, only summed in another order
# (a loop over situations against numpy's einsum): they agree to a few ulps, far below 1e-12;
# one cycle in the wrong bin would change a bin by at least one cycle × mileage / L × usage.
ORDER_RTOL = 1e-12


@pytest.fixture(scope="module")
def result() -> CampaignResult:
    return run_campaign(A, DEFAULT_VEHICLE, SETTINGS, SEED)


def _customers(result: CampaignResult, criterion: str) -> list[int]:
    """The 50 % and 99 % customers: two different simulated customers' usage mixes."""
    return [result.quantile_customer(q, criterion) for q in (0.5, 0.99)]


def _rebinned(spectrum: RangeSpectrum, edges: np.ndarray) -> np.ndarray:
    """The spectrum's counts summed into ``[0, *subset of its edges]`` bins (underflow first)."""
    fine = spectrum.bins.edges
    # Index in the spectrum of each given edge above 0: entries 0..idx[0] (the underflow and
    # the bins below edges[1]) fall in the first bin, and so on.
    idx = [int(np.flatnonzero(fine == e)[0]) for e in edges[1:]]
    assert edges[0] == 0.0 and idx[-1] == fine.size - 1  # the whole regular span is covered
    bounds = [0, *(i + 1 for i in idx)]
    assert spectrum.counts[-1] == 0.0  # nothing at or above the top edge (docs/spectra.md)
    return np.array([spectrum.counts[a:b].sum() for a, b in itertools.pairwise(bounds)])


# -- (a) the matrix summed over its means is the customer's stored spectrum ------------------
@pytest.mark.parametrize("step", [1, 5])
@pytest.mark.parametrize("criterion", CRITERIA)
def test_range_sums_are_the_stored_spectrum_rebinned(
    result: CampaignResult, criterion: str, step: int
) -> None:
    # Edges that are the spectrum's own (25 a decade) or every 5th of them (5 a decade), with
    # 0 below for its underflow entry: each matrix row is a whole number of spectrum bins.
    edges = np.concatenate([[0.0], result.spectrum_bins[criterion].edges[::step]])
    for c in _customers(result, criterion):
        spectrum = result.customer_spectrum(c, criterion)
        matrix = customer_range_mean(result, c, criterion, range_edges=edges)
        want = _rebinned(spectrum, edges)
        assert np.count_nonzero(want) > 10  # a spectrum worth comparing
        np.testing.assert_allclose(matrix.range_counts, want, rtol=ORDER_RTOL, atol=0.0)
        assert matrix.total == pytest.approx(float(spectrum.counts.sum()), rel=ORDER_RTOL)


@pytest.mark.parametrize("criterion", CRITERIA)
def test_default_matrix_holds_every_cycle_on_its_span(
    result: CampaignResult, criterion: str
) -> None:
    c = result.quantile_customer(0.99, criterion)
    spectrum = result.customer_spectrum(c, criterion)
    matrix = customer_range_mean(result, c, criterion)
    assert isinstance(matrix, RangeMeanMatrix)
    assert (matrix.criterion, matrix.customer, matrix.unit) == (
        criterion,
        c,
        OUTPUT_UNITS[criterion],
    )
    # Every cycle of the spectrum, underflow included, is in the matrix.
    assert matrix.total == pytest.approx(float(spectrum.counts.sum()), rel=ORDER_RTOL)
    edges = matrix.range_edges
    filled = np.flatnonzero(spectrum.counts)
    lower = result.spectrum_bins[criterion].lower
    if filled[0] == 0:  # cycles below the lowest spectrum edge: a first row from 0
        assert edges[0] == 0.0 and edges[1] >= lower
        edges = edges[1:]
    assert edges[0] > 0.0
    # 10 a decade on the spectra's own grid (lower · 10^(k/10)) ...
    k = np.log10(edges / lower) * MATRIX_RANGE_PER_DECADE
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)
    np.testing.assert_allclose(np.diff(k), 1.0, atol=1e-9)
    # ... no wider than the bins the customer's cycles reach: first and last rows hold cycles.
    assert matrix.range_counts[0] > 0 and matrix.range_counts[-1] > 0
    # 24 equal mean bins from the smallest cycle mean to the largest.
    assert matrix.counts.shape == (matrix.range_edges.size - 1, MATRIX_MEAN_BINS)
    np.testing.assert_allclose(np.diff(matrix.mean_edges), np.diff(matrix.mean_edges)[0], rtol=1e-9)
    assert matrix.counts[:, 0].sum() > 0 and matrix.counts[:, -1].sum() > 0


# -- (b) the damage of the counts brackets the customer's stored, exact damage ---------------
@pytest.mark.parametrize("criterion", CRITERIA)
def test_damage_of_the_counts_is_the_stored_damage_within_the_binning_bias(
    result: CampaignResult, criterion: str
) -> None:
    beta = result.settings.basquin_beta
    fine = np.concatenate([[0.0], result.spectrum_bins[criterion].edges])
    for c in _customers(result, criterion):
        stored = float(result.customers[criterion][c])  # Σ n Δ^β of the fused kernel
        for range_edges, per_decade in ((None, MATRIX_RANGE_PER_DECADE), (fine, 25)):
            matrix = customer_range_mean(result, c, criterion, range_edges=range_edges)
            low, high = matrix.range_edges[:-1], matrix.range_edges[1:]
            rows = matrix.range_counts
            # Every cycle of row i has low_i <= Δ < high_i: a bound, not an estimate. 1e-12
            # leaves room for the weights' rounding only.
            assert float(np.sum(rows * low**beta)) <= stored * (1 + 1e-12)
            assert float(np.sum(rows * high**beta)) >= stored * (1 - 1e-12)
            # At the geometric centre, each cycle's Δ^β is off by at most the half-bin factor
            # 10^(±β / (2 · per decade)): ×/÷ 2.0 at 10 a decade, 1.32 at 25 (β = 6). The
            # underflow row has no centre: its cycles (below 1e-4 of the top ranges) count 0.
            inner = low > 0.0
            centred = float(np.sum(rows[inner] * np.sqrt(low[inner] * high[inner]) ** beta))
            bias = 10.0 ** (beta / (2 * per_decade))
            assert stored / bias <= centred <= stored * bias, (centred / stored, per_decade)


# -- the cycles themselves: the rainflow package's count of the same regenerated responses ---
def test_matrix_equals_the_rainflow_package_count_of_the_regenerated_roads(
    result: CampaignResult,
) -> None:
    criterion = "unsprung_acceleration"
    c = result.quantile_customer(0.99, criterion)
    matrix = customer_range_mean(result, c, criterion)
    s = int(result.customer_simulation[c])
    usage = result.customer_usage_percent[c] / 100.0
    want = np.zeros_like(matrix.counts)
    for j, situation in enumerate(SITUATIONS):
        _, _, speed, profile = regenerate_road(A, result.settings, SEED, s, j)
        car = DEFAULT_VEHICLE.quarter_car(situation.payload)
        model = discretize(car, result.settings.spatial_step_m / (speed / 3.6), hold="foh")
        y = simulate_discrete(model, profile.heights, outputs=(criterion,))[:, 0]
        rng, mean, count = np.array([cy[:3] for cy in rainflow.extract_cycles(y)]).T
        hist, _, _ = np.histogram2d(
            rng, mean, bins=[matrix.range_edges, matrix.mean_edges], weights=count
        )
        want += usage[j] * hist
    want *= result.settings.mileage_km / result.settings.profile_length_km
    # Usage read back from percent: a relative rounding of an ulp or two per weight.
    np.testing.assert_allclose(matrix.counts, want, rtol=ORDER_RTOL, atol=0.0)


# -- (c) determinism, and more than one road per situation ------------------------------------
def test_the_matrix_is_deterministic_and_survives_a_saved_result(
    result: CampaignResult, tmp_path: Path
) -> None:
    c = result.quantile_customer(0.99, "sprung_acceleration")
    first = customer_range_mean(result, c, "sprung_acceleration")
    again = customer_range_mean(result, c, "sprung_acceleration")
    for name in ("range_edges", "mean_edges", "counts"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))
    result.save(tmp_path / "result.json")
    loaded = CampaignResult.load(tmp_path / "result.json", verify=True)
    read = customer_range_mean(loaded, c, "sprung_acceleration")
    np.testing.assert_array_equal(read.range_edges, first.range_edges)
    np.testing.assert_array_equal(read.mean_edges, first.mean_edges)
    # The loaded usage is the stored percentages / 100: equal to an ulp or two.
    np.testing.assert_allclose(read.counts, first.counts, rtol=ORDER_RTOL, atol=0.0)


def test_every_road_of_a_situation_is_counted() -> None:
    settings = dataclasses.replace(SETTINGS, roads_per_situation=2, criteria=CRITERIA[:1])
    two = run_campaign(A, DEFAULT_VEHICLE, settings, SEED)
    criterion = CRITERIA[0]
    edges = np.concatenate([[0.0], two.spectrum_bins[criterion].edges[::5]])
    for c in _customers(two, criterion):
        spectrum = two.customer_spectrum(c, criterion)
        matrix = customer_range_mean(two, c, criterion, range_edges=edges)
        np.testing.assert_allclose(
            matrix.range_counts, _rebinned(spectrum, edges), rtol=ORDER_RTOL, atol=0.0
        )
        assert customer_range_mean(two, c, criterion).total == pytest.approx(
            float(spectrum.counts.sum()), rel=ORDER_RTOL
        )


# -- given edges, and what is refused ---------------------------------------------------------
def test_given_edges_one_pass_equals_the_two_pass_matrix(result: CampaignResult) -> None:
    criterion = "tyre_force"
    c = result.quantile_customer(0.9, criterion)
    default = customer_range_mean(result, c, criterion)
    given = customer_range_mean(
        result, c, criterion, range_edges=default.range_edges, mean_edges=default.mean_edges
    )
    np.testing.assert_array_equal(given.counts, default.counts)
    # Edges that leave cycles out: refused by default, dropped when asked.
    narrow = default.mean_edges[6:-6]
    with pytest.raises(ValueError, match="outside the matrix edges"):
        customer_range_mean(result, c, criterion, mean_edges=narrow)
    dropped = customer_range_mean(result, c, criterion, mean_edges=narrow, outside="drop")
    np.testing.assert_allclose(dropped.counts, default.counts[:, 6:-6], rtol=ORDER_RTOL, atol=0.0)
    assert dropped.total < default.total


def test_bad_requests_are_refused(result: CampaignResult) -> None:
    with pytest.raises(ValueError, match="criterion must be one of"):
        customer_range_mean(result, 0, "suspension_force")
    with pytest.raises(ValueError, match=r"customer must be in 0\.\.49"):
        customer_range_mean(result, 50, "tyre_force")
    with pytest.raises(ValueError, match="strictly increasing"):
        customer_range_mean(result, 0, "tyre_force", range_edges=[1.0, 1.0, 2.0])
    # A result without spectra: default range edges cannot be had, given ones can.
    bare = dataclasses.replace(
        result,
        simulations=dataclasses.replace(result.simulations, spectra={}, spectrum_bins={}),
    )
    with pytest.raises(ResultError, match="give range_edges"):
        customer_range_mean(bare, 0, "tyre_force")
    edges = customer_range_mean(result, 0, "tyre_force").range_edges
    got = customer_range_mean(bare, 0, "tyre_force", range_edges=edges)
    assert got.total == pytest.approx(customer_range_mean(result, 0, "tyre_force").total)


def test_range_edges_of_a_spectrum() -> None:
    from roadload._fused import RangeBins

    bins = RangeBins(1.0, 1000.0, 25)  # 75 bins, edges 10^(i/25)
    counts = np.zeros(bins.n_bins + 2)
    counts[[8, 30]] = 1.0  # bins [10^(7/25), 10^(8/25)) and [10^(29/25), 10^(30/25))
    sp = RangeSpectrum(bins, counts, counts, counts)
    # 10 a decade: from 10^(2/10) (at or below 10^(7/25)) to 10^(12/10) (at or above 10^(30/25)).
    np.testing.assert_allclose(matrix_range_edges(sp), 10.0 ** (np.arange(2, 13) / 10), rtol=1e-15)
    # 5 a decade divides 25: a subset of the spectrum's own edges, the very floats.
    sub = matrix_range_edges(sp, per_decade=5)
    assert set(sub) <= set(bins.edges)
    counts[0] = 2.0  # underflow: a row from 0 first, up to the first edge of the rest
    under = matrix_range_edges(RangeSpectrum(bins, counts, counts, counts))
    assert under[0] == 0.0
    np.testing.assert_array_equal(under[1:], matrix_range_edges(sp))
    counts[-1] = 1.0  # overflow: its largest range is needed, and becomes the last edge
    over = RangeSpectrum(bins, counts, counts, counts)
    with pytest.raises(ValueError, match="give max_range"):
        matrix_range_edges(over)
    assert matrix_range_edges(over, max_range=5000.0)[-1] == 5000.0
    with pytest.raises(ValueError, match="no cycles"):
        matrix_range_edges(RangeSpectrum(bins, *np.zeros((3, bins.n_bins + 2))))
    with pytest.raises(ValueError, match="per_decade"):
        matrix_range_edges(sp, per_decade=50)
    assert math.isclose(float(matrix_range_edges(sp, per_decade=1)[-1]), 100.0)
