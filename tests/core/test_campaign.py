"""Simulated campaigns: determinism, chunking, truncation, drill-down, cancellation, findings."""

import tracemalloc

import numpy as np
import pytest

from roadload import (
    DEFAULT_VEHICLE,
    CampaignCancelled,
    CampaignSettings,
    SimulationBlock,
    compare,
    reference_region,
    regenerate_road,
    run_campaign,
    run_simulations,
    simulate_customers,
    split_indices,
)
from roadload._campaign import TruncationError, _truncated_normal
from roadload._quarter_car import simulate
from roadload._rainflow import pseudo_damage

SMALL = CampaignSettings(
    simulations_per_situation=5,
    profile_length_km=0.4,
    virtual_customers=80,
    bootstrap_replicates=50,
)
A = reference_region("A")


def assert_blocks_equal(a: SimulationBlock, b: SimulationBlock) -> None:
    np.testing.assert_array_equal(a.indices, b.indices)
    for c in a.damage:
        np.testing.assert_array_equal(a.damage[c], b.damage[c])
    np.testing.assert_array_equal(a.s0, b.s0)
    np.testing.assert_array_equal(a.theta, b.theta)
    np.testing.assert_array_equal(a.speed_kmh, b.speed_kmh)


@pytest.fixture(scope="module")
def whole() -> SimulationBlock:
    return simulate_customers(A, DEFAULT_VEHICLE, SMALL, 7, range(5))


@pytest.mark.parametrize("chunks", [1, 2, 5])
def test_any_split_into_chunks_gives_identical_numbers(whole: SimulationBlock, chunks: int) -> None:
    parts = [
        simulate_customers(A, DEFAULT_VEHICLE, SMALL, 7, g)
        for g in reversed(split_indices(5, chunks))
    ]
    assert_blocks_equal(SimulationBlock.concatenate(parts), whole)


@pytest.mark.parametrize("workers", [1, 2, 5])
def test_any_number_of_workers_gives_identical_numbers(
    whole: SimulationBlock, workers: int
) -> None:
    assert_blocks_equal(run_simulations(A, DEFAULT_VEHICLE, SMALL, 7, workers=workers), whole)


def test_same_seed_same_result_other_seed_other_result() -> None:
    r1 = run_campaign(A, DEFAULT_VEHICLE, SMALL, 3)
    r2 = run_campaign(A, DEFAULT_VEHICLE, SMALL, 3, workers=2)
    r3 = run_campaign(A, DEFAULT_VEHICLE, SMALL, 4)
    d1, d2, d3 = r1.to_dict(), r2.to_dict(), r3.to_dict()
    for key in (
        "simulations",
        "customers",
        "quantiles",
        "design_quantile_interval",
        "draws",
        "customer_simulation",
        "convergence",
    ):
        assert d1[key] == d2[key], key
        assert d1[key] != d3[key], key


def test_a_customer_does_not_depend_on_the_campaign_size() -> None:
    big = CampaignSettings(simulations_per_situation=9, profile_length_km=0.4)
    a = simulate_customers(A, DEFAULT_VEHICLE, SMALL, 7, [3])
    b = simulate_customers(A, DEFAULT_VEHICLE, big, 7, [3])
    assert_blocks_equal(a, b)


def test_drill_down_regenerates_the_simulated_road(whole: SimulationBlock) -> None:
    for s, j in [(0, 0), (4, 14), (2, 7)]:
        s0, theta, speed, profile = regenerate_road(A, SMALL, 7, s, j)
        assert (s0, theta, speed) == (whole.s0[s, j], whole.theta[s, j], whole.speed_kmh[s, j])
        payload = ("0%", "50%", "100%")[j % 3]
        y = simulate(
            DEFAULT_VEHICLE.quarter_car(payload),
            profile.heights,
            0.05,
            speed / 3.6,
            outputs=("sprung_acceleration",),
        )
        assert pseudo_damage(y[:, 0], 6.0) == pytest.approx(
            whole.damage["sprung_acceleration"][s, j], rel=1e-12
        )
    with pytest.raises(ValueError, match="situation"):
        regenerate_road(A, SMALL, 7, 0, 15)


def test_variant_reuses_roads_and_speeds(whole: SimulationBlock) -> None:
    stiff = DEFAULT_VEHICLE.with_overrides({"tyre_stiffness_factor": 1.25})
    v = simulate_customers(A, stiff, SMALL, 7, range(5))
    np.testing.assert_array_equal(v.s0, whole.s0)
    np.testing.assert_array_equal(v.theta, whole.theta)
    np.testing.assert_array_equal(v.speed_kmh, whole.speed_kmh)
    assert not np.array_equal(
        v.damage["unsprung_acceleration"], whole.damage["unsprung_acceleration"]
    )


def test_truncations_redraw() -> None:
    """Redraw (not clip) below the bound: accepted values follow the truncated normal.

    N(0.3, 0.5²) truncated at 0.2: mean = μ + σ φ(α)/(1 − Φ(α)) with α = −0.2, i.e. 0.6376.
    20 000 draws: SE of the mean ≈ 0.33/141 = 0.0023, tolerance ≈ 4 SE.
    """
    rng = np.random.default_rng(0)
    x = np.array(
        [_truncated_normal(0.3, 0.5, lambda v: v >= 0.2, rng, "theta") for _ in range(20000)]
    )
    assert x.min() >= 0.2
    assert x.mean() == pytest.approx(0.6376, abs=0.01)
    with pytest.raises(TruncationError, match="theta"):
        _truncated_normal(-10.0, 0.1, lambda v: v >= 0.2, rng, "theta")
    b = simulate_customers(reference_region("B"), DEFAULT_VEHICLE, SMALL, 1, range(5))
    assert b.s0.min() > 0 and b.theta.min() >= 0.2 and b.speed_kmh.min() >= 5.0


def test_progress_and_cancellation() -> None:
    ticks: list[int] = []
    simulate_customers(A, DEFAULT_VEHICLE, SMALL, 1, [0, 1], progress=ticks.append)
    assert sum(ticks) == 30
    polls = iter(range(100))
    with pytest.raises(CampaignCancelled):
        simulate_customers(
            A, DEFAULT_VEHICLE, SMALL, 1, [0, 1], should_cancel=lambda: next(polls) >= 3
        )


def test_only_one_profile_is_alive_at_a_time() -> None:
    """Peak traced memory of one customer's 15 situations stays near one profile's worth.

    A 2 km profile is 40 000 float64 samples (0.32 MB); holding the 15 profiles of a customer
    would take 4.8 MB. One profile with its FFT buffers and responses needs about 1.5 MB, so
    3 MB separates the two.
    """
    s = CampaignSettings(simulations_per_situation=1, profile_length_km=2.0)
    simulate_customers(A, DEFAULT_VEHICLE, s, 1, [0])  # warm caches and kernels
    tracemalloc.start()
    simulate_customers(A, DEFAULT_VEHICLE, s, 1, [0])
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 3e6, f"peak {peak / 1e6:.2f} MB"


def test_paper_findings_are_reproduced() -> None:
    """Region B is markedly more severe than A, and the stiffer tyre shortens life (paper §4).

    Size: N = 20 simulated customers × 15 situations × 2 km, the regions' own M (2000, 500),
    seed 1. At that size both effects are resolved: the 95 % bootstrap interval of each ratio of
    99 % damages lies above 1 (measured: B/A 89 [37, 169] sprung; A with kt × 1.25 / A 1.68
    [1.62, 1.87], paired through common random numbers). The reference size (50 × 20 km) gives
    the same picture (benchmarks/paper_findings.py).
    """
    s = CampaignSettings(simulations_per_situation=20, profile_length_km=2.0)
    a = run_campaign(A, DEFAULT_VEHICLE, s, 1, workers=2)
    b = run_campaign(reference_region("B"), DEFAULT_VEHICLE, s, 1, workers=2)
    kt = run_campaign(
        A, DEFAULT_VEHICLE, s, 1, workers=2, vehicle_overrides={"tyre_stiffness_factor": 1.25}
    )
    for criterion in ("sprung_acceleration", "unsprung_acceleration"):
        cmp = compare({"A": a, "B": b, "A_kt": kt}, "A", criterion=criterion)
        ref, tb, tk = cmp.tables
        assert tb.design_ratio.estimate >= 2.0 and tb.design_ratio.low > 1.0, criterion
        assert tk.paired
        assert tk.design_ratio.estimate >= 1.1 and tk.design_ratio.low > 1.0, criterion
        # shorter lives at every listed quantile
        for q in ref.life_km:
            assert tb.life_km[q] < ref.life_km[q] and tk.life_km[q] < ref.life_km[q]
