"""Rainflow range spectra counted in the fused kernel.

The reference is a histogram of ``roadload.rainflow_cycles`` of the separately simulated output on
the same edges: the kernel's counts and range sums must equal it exactly, and asking for spectra
must not change a bit of the damage. The damage recomputed from a spectrum is then compared with
the exact one at β = 3, 6 and 9.
"""

import math

import numba
import numpy as np
import pytest

from roadload import (
    DEFAULT_VEHICLE,
    CampaignSettings,
    Cycles,
    DiscreteModel,
    _fused,
    discretize,
    generate_profile,
    pseudo_damage,
    rainflow_cycles,
    reference_region,
    regenerate_road,
    simulate_discrete,
)
from roadload._fused import (
    DEFAULT_RANGE_SPANS,
    RangeBins,
    RangeSpectrum,
    _range_bin,
    default_range_bins,
    simulate_damage,
)
from roadload._quarter_car import ALL_OUTPUTS
from roadload._situations import SITUATIONS

DX = 0.05  # m
CAR = DEFAULT_VEHICLE.quarter_car("50%")
BINS = [default_range_bins(o) for o in ALL_OUTPUTS]


@pytest.fixture(scope="module")
def road() -> np.ndarray:
    """A 3 km city road, float32 as the campaign makes it."""
    profile = generate_profile(1.1e-4, 1.28, 3_000.0, np.random.default_rng(8), dtype=np.float32)
    return profile.heights


def histogram(bins: RangeBins, signal: np.ndarray) -> list[np.ndarray]:
    """Σ n, Σ n·Δ and Σ n·Δ² per bin of the cycles of a signal, by numpy.histogram."""
    cycles = rainflow_cycles(signal)
    # [0, e0), the regular bins [e_i-1, e_i), then [e_n, inf]: the spectrum's layout
    edges = np.concatenate([[0.0], bins.edges, [np.inf]])
    n, r = cycles.counts, cycles.ranges
    return [np.histogram(r, edges, weights=w)[0] for w in (n, n * r, n * r * r)]


def assert_spectra_exact(
    model: DiscreteModel,
    u: np.ndarray,
    beta: float,
    outputs: tuple[str, ...],
    bins: list[RangeBins],
) -> list[RangeSpectrum]:
    damage, spectra = simulate_damage(model, u, beta, outputs=outputs, spectra=bins)
    y = simulate_discrete(model, np.asarray(u, dtype=np.float64), outputs=outputs)
    # the spectra change no bit of the damage, which is still the separate path's
    np.testing.assert_array_equal(damage, simulate_damage(model, u, beta, outputs=outputs))
    np.testing.assert_array_equal(
        damage, [pseudo_damage(y[:, k], beta) for k in range(len(outputs))]
    )
    for k, (spectrum, b) in enumerate(zip(spectra, bins, strict=True)):
        assert spectrum.bins == b
        counts, sums, squares = histogram(b, y[:, k])
        # Counts are sums of 1 and 0.5: exact in any order.
        np.testing.assert_array_equal(spectrum.counts, counts, err_msg=outputs[k])
        # The moments: numpy.histogram adds in its own order, so against it 1e-12 relative
        # (a few hundred positive terms per bin, each rounded once).
        np.testing.assert_allclose(spectrum.range_sums, sums, rtol=1e-12, err_msg=outputs[k])
        np.testing.assert_allclose(spectrum.range_square_sums, squares, rtol=1e-12)
        # bins.spectrum adds the same terms in the same (cycle) order: equal to the last bit.
        ref = b.spectrum(rainflow_cycles(y[:, k]))
        for name in ("counts", "range_sums", "range_square_sums"):
            np.testing.assert_array_equal(
                getattr(spectrum, name), getattr(ref, name), err_msg=f"{outputs[k]} {name}"
            )
    return spectra


# ------------------------------------------------------------------------------------------------
# The kernel's counts are the histogram of the cycles
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("hold", ["foh", "zoh"])
@pytest.mark.parametrize("speed_kmh", [30.0, 90.0])
def test_kernel_spectra_equal_the_histogram_of_rainflow_cycles(
    road: np.ndarray, hold: str, speed_kmh: float
) -> None:
    model = discretize(CAR, DX / (speed_kmh / 3.6), hold=hold)
    for u in (road, road.astype(np.float64)):
        spectra = assert_spectra_exact(model, u, 6.0, ALL_OUTPUTS, BINS)
        for spectrum in spectra:
            assert spectrum.counts[1:-1].sum() > 100  # many cycles, in the regular bins
            assert spectrum.overflow == 0.0


def test_kernel_spectra_subsets_betas_and_bin_layouts(road: np.ndarray) -> None:
    model = discretize(CAR, DX / (50 / 3.6))
    layouts = {
        # coarse, fine, and a narrow span: many cycles in the underflow and the overflow
        "coarse": [RangeBins(1e-3, 1e4, 1) for _ in ALL_OUTPUTS],
        "fine": [default_range_bins(o, per_decade=200) for o in ALL_OUTPUTS],
        "narrow": [RangeBins(0.1, 1.0, 25) for _ in ALL_OUTPUTS],
    }
    for bins in layouts.values():
        for outputs, chosen in (
            (ALL_OUTPUTS, bins),
            (("tyre_force",), bins[4:5]),
            (("unsprung_acceleration", "sprung_acceleration"), bins[:2]),
        ):
            for beta in (3.0, 2.7):
                assert_spectra_exact(model, road, beta, outputs, chosen)
    narrow = simulate_damage(model, road, 6.0, outputs=ALL_OUTPUTS, spectra=layouts["narrow"])[1]
    assert narrow[0].counts[0] > 0 and narrow[4].overflow > 0  # both ends are exercised


def test_kernel_spectra_on_the_dense_kernel_and_tied_signals(road: np.ndarray) -> None:
    model = discretize(CAR, DX / (50 / 3.6))
    model.__dict__["_modal"] = None  # no block-diagonal form: the dense recursion
    assert_spectra_exact(model, road, 6.0, ALL_OUTPUTS, BINS)
    # C = 0, outputs affine in u: heights on a 1 cm grid give tied ranges, some on bin edges
    ties = DiscreteModel(
        phi=np.diag([0.9, 0.8, 0.3, 0.2]),
        gamma=np.array([0.3, -0.2, 0.1, 0.4]),
        c=np.zeros((4, 4)),
        d=np.array([1.0, -2.0, 0.5, 3.0]),
        dt=0.01,
        hold="zoh",
    )
    u = np.round(np.random.default_rng(3).standard_normal(6000) * 3.0) * 0.01
    bins = [RangeBins(0.01, 1.0, 2)] * 4  # edges 0.01, 0.0316.., 0.1, ...: 0.01 and 0.1 are hit
    spectra = assert_spectra_exact(
        ties, u, 3.0, ("suspension_travel", "sprung_displacement", "sprung_acceleration",
                       "unsprung_acceleration"), bins,
    )  # fmt: skip
    assert all(s.counts[1] > 0 for s in spectra)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 511, 512, 513, 1025])
def test_short_signals_and_block_edges(road: np.ndarray, n: int) -> None:
    model = discretize(CAR, DX / (50 / 3.6))
    spectra = assert_spectra_exact(model, road[500 : 500 + n], 6.0, ALL_OUTPUTS, BINS)
    if n == 1:
        assert all(s.counts.sum() == 0.0 for s in spectra)  # no cycle, as rainflow_cycles


def test_the_separate_path_gives_the_kernels_spectra(
    road: np.ndarray, monkeypatch: pytest.MonkeyPatch
) -> None:
    """When the kernel declines (unsafe magnitudes), the fallback bins the same cycles."""
    model = discretize(CAR, DX / (50 / 3.6))
    want_d, want_s = simulate_damage(model, road, 6.0, outputs=ALL_OUTPUTS, spectra=BINS)

    def declines(*args: object) -> bool:
        return False

    monkeypatch.setattr(_fused, "_damage_spectra_kernel", declines)
    got_d, got_s = simulate_damage(model, road, 6.0, outputs=ALL_OUTPUTS, spectra=BINS)
    np.testing.assert_array_equal(got_d, want_d)
    for got, want in zip(got_s, want_s, strict=True):
        np.testing.assert_array_equal(got.counts, want.counts)
        np.testing.assert_array_equal(got.range_sums, want.range_sums)
        np.testing.assert_array_equal(got.range_square_sums, want.range_square_sums)


def test_without_spectra_the_damage_only_kernel_runs(
    road: np.ndarray, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The default call never enters the spectra kernel (its speed and numbers are untouched)."""
    model = discretize(CAR, DX / (50 / 3.6))
    want = simulate_damage(model, road, 6.0, outputs=ALL_OUTPUTS)

    def forbidden(*args: object) -> bool:
        raise AssertionError("the spectra kernel ran without spectra")

    monkeypatch.setattr(_fused, "_damage_spectra_kernel", forbidden)
    # _damage_kernel is compiled: it calls the compiled spectra kernel, not the module attribute
    np.testing.assert_array_equal(simulate_damage(model, road, 6.0, outputs=ALL_OUTPUTS), want)


def test_bad_spectra_arguments() -> None:
    model = discretize(CAR, DX / (50 / 3.6))
    u = np.sin(np.arange(100) * 0.3) * 0.01
    with pytest.raises(ValueError, match="one RangeBins per output"):
        simulate_damage(model, u, 6.0, outputs=ALL_OUTPUTS[:2], spectra=BINS[:1])
    with pytest.raises(ValueError, match="one RangeBins per output"):
        simulate_damage(model, u, 6.0, outputs=ALL_OUTPUTS[:1], spectra=[(1e-3, 1.0)])  # type: ignore[list-item]
    for lower, upper in ((0.0, 1.0), (1.0, 1.0), (2.0, 1.0), (1e-3, math.inf), (math.nan, 1.0)):
        with pytest.raises(ValueError, match="lower < upper"):
            RangeBins(lower, upper)
    for per_decade in (0, 1001, 2.5, True):
        with pytest.raises(ValueError, match="per_decade"):
            RangeBins(1e-3, 1.0, per_decade)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown output"):
        default_range_bins("wheel_force")


# ------------------------------------------------------------------------------------------------
# Binning without a logarithm
# ------------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def bin_all(ranges: np.ndarray, edges: np.ndarray, lut: np.ndarray, key0: int, shift: int,
            nbins: int) -> np.ndarray:  # fmt: skip
    cell = np.empty(1)
    bits = cell.view(np.int64)
    out = np.empty(ranges.size, dtype=np.int64)
    for k in range(ranges.size):
        out[k] = _range_bin(ranges[k], edges, lut, key0, shift, nbins, cell, bits)
    return out


@pytest.mark.parametrize(
    ("lower", "upper", "per_decade"),
    [(1e-4, 1e3, 25), (1e-3, 1e4, 10), (0.1, 1e6, 1), (3.7e-7, 0.02, 7), (1e-300, 1e-290, 100),
     (1.0, 1.5, 1000), (1e-3, 1e300, 3)],
)  # fmt: skip
def test_bit_lookup_equals_searchsorted(lower: float, upper: float, per_decade: int) -> None:
    bins = RangeBins(lower, upper, per_decade)
    e = bins.edges
    # Where a table could go wrong: every edge and its neighbours one ulp away, the cell bounds
    # of the table (powers of two times 1 + j/2^k), values outside, and random log-uniform ones.
    lut, key0, shift = bins._lookup
    cells = (np.arange(key0, key0 + lut.size + 1, dtype=np.int64) << shift).view(np.float64)
    rng = np.random.default_rng(per_decade)
    span = np.log(e[-1] / e[0])
    values = np.concatenate(
        [
            e, np.nextafter(e, 0.0), np.nextafter(e, np.inf),
            cells, np.nextafter(cells, 0.0), np.nextafter(cells, np.inf),
            [0.0, 0.5 * e[0], 2.0 * e[-1], 1e308],
            e[0] * np.exp(np.minimum(rng.uniform(-0.1, 1.1, 20_000) * span, 700.0)),
        ]
    )  # fmt: skip
    got = bin_all(values, np.ascontiguousarray(e), lut, key0, shift, bins.n_bins)
    np.testing.assert_array_equal(got, bins.index(values))


def test_bins_cover_the_span_with_the_asked_density() -> None:
    for output, (lower, upper) in DEFAULT_RANGE_SPANS.items():
        bins = default_range_bins(output)
        assert bins.edges[0] == lower and bins.edges[-1] >= upper
        assert bins.edges[-2] < upper  # no bin more than needed
        np.testing.assert_allclose(np.diff(np.log10(bins.edges)), 1 / 25, rtol=1e-9)
    assert RangeBins(1e-3, 1e4).n_bins == 7 * 25  # whole decades: no extra bin from rounding


# ------------------------------------------------------------------------------------------------
# Damage from the spectrum alone
# ------------------------------------------------------------------------------------------------


def test_spectrum_damage_is_exact_where_it_must_be() -> None:
    cycles = Cycles(
        np.array([0.02, 0.3, 0.31, 5.0, 40.0]), np.zeros(5), np.array([1, 0.5, 1, 1, 0.5])
    )
    bins = RangeBins(0.1, 10.0, 25)  # 0.02 under, 40 over, the rest in bins of one cycle each
    spectrum = bins.spectrum(cycles)
    for beta in (0.0, 1.0, 2.0):  # Σ n, Σ n·Δ and Σ n·Δ² are the moments themselves
        assert spectrum.damage(beta) == pytest.approx(cycles.pseudo_damage(beta), rel=1e-14)
    # One cycle per bin: its mean range is its range, so any β is exact (to rounding).
    for beta in (3.0, 6.0, 9.0):
        assert spectrum.damage(beta) == pytest.approx(cycles.pseudo_damage(beta), rel=1e-13)
    assert spectrum.overflow == 0.5 and spectrum.counts[0] == 1.0
    levels, above = spectrum.exceedance()
    np.testing.assert_array_equal(levels, bins.edges)
    assert (
        above[0] == 3.0 and above[-1] == 0.5
    )  # 0.3, 0.31, 5, 40 at or above 0.1 (0.5 + 1 + 1 + 0.5)


@pytest.mark.parametrize(("per_decade", "beta"), [(10, 6.0), (25, 6.0), (25, 9.0)])
def test_the_centre_bias_of_a_flat_spectrum(per_decade: int, beta: float) -> None:
    """The issue's figure: for ranges spread evenly in log, the bin centre underestimates Δ^β by
    sinh(x)/x, x = β ln10 / (2·per_decade): 8.2 % at 10 a decade and β = 6, 1.3 % at 25."""
    rng = np.random.default_rng(1)
    r = 10.0 ** rng.uniform(-1.0, 2.0, 400_000)
    cycles = Cycles(r, np.zeros(r.size), np.ones(r.size))
    spectrum = RangeBins(0.1, 100.0, per_decade).spectrum(cycles)
    exact = cycles.pseudo_damage(beta)
    x = beta * math.log(10.0) / (2 * per_decade)
    theory = x / math.sinh(x)
    # 400 000 ranges: the sampling scatter of the ratio is ~0.3 % at β = 9 (the top bins'
    # counts); 1 % of tolerance is a third of the 25-a-decade bias at β = 9 it must show.
    assert spectrum.damage(beta, method="centre") / exact == pytest.approx(theory, abs=0.01)
    # From each bin's mean and spread the bias is gone: what is left is the third-order term
    # of the expansion, below 1e-4 at β = 9 for ranges within a 25-a-decade bin, and ~6e-4 at
    # 10 a decade and β = 6 (the term scales with the bin width cubed).
    assert spectrum.damage(beta) / exact == pytest.approx(1.0, abs=1e-3)


def test_spectrum_damage_against_exact_on_campaign_roads() -> None:
    """Every output, β = 3, 6, 9, 25 a decade, on a campaign's roads (2 customers × 15
    situations × 5 km of region A): the damage from the spectra vs ``pseudo_damage``.

    Measured here, worst output: from the mean and spread per bin ("mean"), per profile 0.001 %,
    0.022 % and 0.20 % at β = 3, 6, 9, and 0.05 % for the sum of the 30 profiles; from the
    counts alone ("centre"), per profile 2.6 %, 18 % and 41 %, for the sum 0.9 %, 8.0 % and 24 %
    (the body displacement, whose damage sits in a few large cycles; the accelerations 1.8 %
    and 5.8 % at β = 6 and 9).
    """
    region = reference_region("A")
    settings = CampaignSettings(simulations_per_situation=2, profile_length_km=5.0)
    betas = (3.0, 6.0, 9.0)
    exact = {b: np.zeros(len(ALL_OUTPUTS)) for b in betas}
    spectra: list[list[RangeSpectrum]] = []
    worst_mean = dict.fromkeys(betas, 0.0)
    for customer in range(2):
        for j, situation in enumerate(SITUATIONS):
            _, _, speed, profile = regenerate_road(region, settings, 11, customer, j)
            model = discretize(DEFAULT_VEHICLE.quarter_car(situation.payload), DX / (speed / 3.6))
            d6, found = simulate_damage(
                model, profile.heights, 6.0, outputs=ALL_OUTPUTS, spectra=BINS
            )
            spectra.append(found)
            for b in betas:
                d = (
                    d6
                    if b == 6.0
                    else simulate_damage(model, profile.heights, b, outputs=ALL_OUTPUTS)
                )
                exact[b] += d
                for k, spectrum in enumerate(found):
                    # Per profile, against the exact value; and the centre can never be off by
                    # more than half a bin in every cycle: 10^(β/50) in ratio.
                    worst_mean[b] = max(worst_mean[b], abs(spectrum.damage(b) / d[k] - 1.0))
                    ratio = spectrum.damage(b, method="centre") / d[k]
                    bound = 10.0 ** (b / (2 * 25))
                    assert 1.0 / bound <= ratio <= bound
    for b in betas:
        # The acceptance asks 2 %; per profile the second-order expansion does 0.2 % at worst
        # (above), so 0.5 % per profile still fails on any wrong moment or bin.
        assert worst_mean[b] < 0.005, (b, worst_mean[b])
    for k, output in enumerate(ALL_OUTPUTS):
        total = RangeSpectrum.combine([s[k] for s in spectra], np.ones(len(spectra)))
        for b in betas:
            # The acceptance: within 2 % at β = 3, 6 and 9 from the spectra alone.
            assert total.damage(b) == pytest.approx(exact[b][k], rel=0.02), (output, b)


def test_combine_is_the_weighted_sum() -> None:
    bins = RangeBins(0.1, 10.0, 5)
    a = bins.spectrum(Cycles(np.array([0.2, 3.0]), np.zeros(2), np.array([1.0, 0.5])))
    b = bins.spectrum(Cycles(np.array([0.2, 50.0]), np.zeros(2), np.array([0.5, 1.0])))
    both = RangeSpectrum.combine([a, b], [2.0, 4.0])
    np.testing.assert_array_equal(both.counts, 2.0 * a.counts + 4.0 * b.counts)
    np.testing.assert_array_equal(both.range_sums, 2.0 * a.range_sums + 4.0 * b.range_sums)
    np.testing.assert_array_equal(
        both.range_square_sums, 2.0 * a.range_square_sums + 4.0 * b.range_square_sums
    )
    assert both.damage(3.0) == pytest.approx(2.0 * a.damage(3.0) + 4.0 * b.damage(3.0), rel=1e-12)
    with pytest.raises(ValueError, match="different bins"):
        RangeSpectrum.combine(
            [a, RangeBins(0.1, 10.0, 6).spectrum(Cycles(np.ones(1), np.zeros(1), np.ones(1)))],
            [1, 1],
        )
    with pytest.raises(ValueError, match="weight"):
        RangeSpectrum.combine([a, b], [1.0, -1.0])
