"""Simulated campaigns: determinism, chunking, truncation, drill-down, cancellation, findings."""

import dataclasses
import math
import tracemalloc

import numpy as np
import pytest
from scipy import integrate, stats

import roadload._campaign as campaign_module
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
from roadload._campaign import (
    STREAM_QUANTITIES,
    TruncationError,
    _situation_road,
    _truncated_normal,
    customer_generator,
    road_stream_key,
)
from roadload._quarter_car import simulate
from roadload._rainflow import pseudo_damage
from roadload._road import generate_profile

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


def test_drill_down_rebuilds_the_simulated_road_bit_for_bit(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The profile, ratios, S0, θ and speed of `regenerate_road` are those the campaign used."""
    used: list[tuple[float, float, object]] = []

    def recording(s0: float, theta: float, *args: object, **kwargs: object) -> object:
        profile = generate_profile(s0, theta, *args, **kwargs)  # type: ignore[arg-type]
        used.append((s0, theta, profile))
        return profile

    monkeypatch.setattr(campaign_module, "generate_profile", recording)
    block = simulate_customers(A, DEFAULT_VEHICLE, SMALL, 7, [2, 4])
    monkeypatch.undo()
    assert len(used) == 2 * 15
    for row, s in enumerate((2, 4)):
        for j in range(15):
            s0_used, theta_used, p_used = used[15 * row + j]
            s0, theta, speed, profile = regenerate_road(A, SMALL, 7, s, j)
            assert (s0, theta) == (s0_used, theta_used) == (block.s0[row, j], block.theta[row, j])
            assert speed == block.speed_kmh[row, j]
            assert p_used.heights.dtype == np.float32  # type: ignore[attr-defined]
            # float64 widening of float32 is exact, so equality here is bit for bit
            np.testing.assert_array_equal(
                profile.heights,
                p_used.heights.astype(np.float64),  # type: ignore[attr-defined]
            )
            np.testing.assert_array_equal(
                profile.section_ratios,
                p_used.section_ratios,  # type: ignore[attr-defined]
            )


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


def _truncated_moments(mean: float, std: float, lower: float) -> tuple[float, float, float]:
    """Mean, standard deviation and kurtosis of N(mean, std²) truncated below at ``lower``.

    By quadrature in ``t = (x − lower)/std`` with the unnormalised density
    ``exp(−αt − t²/2 + c)``, α = (lower − mean)/std, c keeping its peak at 1: stable for any α,
    where the closed form 1 + αλ − λ² of the variance cancels catastrophically in the far tail.
    """
    alpha = (lower - mean) / std
    peak = max(0.0, -alpha)
    c = alpha * peak + 0.5 * peak * peak

    def moment(k: int, centre: float = 0.0) -> float:
        value, _ = integrate.quad(
            lambda t: (t - centre) ** k * math.exp(-alpha * t - 0.5 * t * t - c),
            0.0,
            np.inf,
            points=None,
            epsabs=0.0,
            epsrel=1e-12,
            limit=200,
        )
        return float(value)

    z = moment(0)
    m1 = moment(1) / z
    var = moment(2, m1) / z
    kurt = moment(4, m1) / z / var**2
    return lower + std * m1, std * math.sqrt(var), kurt


@pytest.mark.parametrize(
    ("mean", "std", "lower"),
    [
        (0.3, 0.5, 0.2),  # θ-like, α = −0.2
        (1.1e-4, 5e-5, 0.0),  # S0-like, α = −2.2
        (0.0, 1.0, 8.0),  # far tail: F(a) = 1 − 6e-16, the naive inverse breaks down
        (-10.0, 0.1, 0.2),  # α = 102: beyond any rejection loop (Q(α) ≈ 1e-2268)
    ],
)
def test_truncated_draws_follow_the_truncated_normal(mean: float, std: float, lower: float) -> None:
    """Inversion (one uniform per draw) reproduces the analytic truncated mean and std.

    20 000 draws. SE of the mean = σ_T/sqrt(N) = σ_T/141; SE of the std ≈ σ_T sqrt((κ − 1)/(4N))
    with κ the truncated kurtosis (≈ σ_T/283 for a normal-like shape, ≈ σ_T/200 for the
    exponential-like far tail, κ = 9). Tolerances are 4 SE. The KS statistic's 1e-4 quantile is
    2.15/sqrt(N) = 0.015.
    """
    n = 20_000
    rng = np.random.default_rng(0)
    x = np.array([_truncated_normal(mean, std, lower, False, rng, "theta") for _ in range(n)])
    mu_t, sd_t, kurt = _truncated_moments(mean, std, lower)
    assert x.min() >= lower
    assert abs(x.mean() - mu_t) < 4 * sd_t / math.sqrt(n)
    assert abs(x.std() - sd_t) < 4 * sd_t * math.sqrt((kurt - 1.0) / (4 * n))
    alpha = (lower - mean) / std
    ks = stats.kstest(x, stats.truncnorm(alpha, np.inf, loc=mean, scale=std).cdf).statistic
    assert ks < 2.15 / math.sqrt(n)


def test_truncated_draw_takes_one_uniform_and_respects_strict_bounds() -> None:
    # one draw consumes exactly one 64-bit output, whatever the bound
    for lower in (0.0, 0.5, 5.0):
        rng = np.random.default_rng(1)
        _truncated_normal(0.3, 0.5, lower, False, rng, "theta")
        ref = np.random.default_rng(1)
        ref.bit_generator.random_raw()
        assert rng.bit_generator.state == ref.bit_generator.state
    # a strict bound at 0 is never returned, even deep in the lower tail of S0
    rng = np.random.default_rng(2)
    assert min(_truncated_normal(1.0, 1e-3, 0.0, True, rng, "S0") for _ in range(100)) > 0.0
    # σ = 0: the mean if admissible, otherwise an error
    assert _truncated_normal(0.5, 0.0, 0.2, False, rng, "theta") == 0.5
    with pytest.raises(TruncationError, match="theta"):
        _truncated_normal(0.1, 0.0, 0.2, False, rng, "theta")
    with pytest.raises(TruncationError, match="S0"):
        _truncated_normal(0.0, 0.0, 0.0, True, rng, "S0")
    b = simulate_customers(reference_region("B"), DEFAULT_VEHICLE, SMALL, 1, range(5))
    assert b.s0.min() > 0 and b.theta.min() >= 0.2 and b.speed_kmh.min() >= 5.0


def test_stream_keys_are_documented_and_distinct() -> None:
    assert road_stream_key(5, 3, 0, "s0") == (0, 5, 4, 0, 0)
    assert road_stream_key(5, 3, 2, "white_noise") == (0, 5, 4, 2, 3)
    assert sorted(STREAM_QUANTITIES.values()) == [0, 1, 2, 3]
    a = customer_generator(7, 5, 4, 0, 0).random()
    assert a != customer_generator(7, 5, 4, 1, 0).random()
    assert a != customer_generator(7, 5, 4, 0, 1).random()


def test_changing_one_quantity_leaves_the_other_draws_untouched() -> None:
    """A new θ truncation moves θ only; a new speed bound moves speeds only; road k has its own."""
    base = simulate_customers(A, DEFAULT_VEHICLE, SMALL, 7, range(3))
    theta_cut = simulate_customers(
        A, DEFAULT_VEHICLE, dataclasses.replace(SMALL, theta_min=0.5), 7, range(3)
    )
    np.testing.assert_array_equal(theta_cut.s0, base.s0)
    np.testing.assert_array_equal(theta_cut.speed_kmh, base.speed_kmh)
    assert theta_cut.theta.min() >= 0.5 and not np.array_equal(theta_cut.theta, base.theta)
    speed_cut = simulate_customers(
        A, DEFAULT_VEHICLE, dataclasses.replace(SMALL, speed_min_kmh=30.0), 7, range(3)
    )
    np.testing.assert_array_equal(speed_cut.s0, base.s0)
    np.testing.assert_array_equal(speed_cut.theta, base.theta)
    assert speed_cut.speed_kmh.min() >= 30.0
    # same normals, a higher bound: each quantile F_T⁻¹(Φ(z)) can only move up
    assert np.all(speed_cut.speed_kmh >= base.speed_kmh)
    # the white noise of a profile is its own stream: the ratios and heights of road 0 do not
    # change when a second road of the same situation is drawn, and road 1 differs from road 0
    s0, theta, p0 = _situation_road(A, SMALL, 7, 1, 4)
    _, _, p1 = _situation_road(A, SMALL, 7, 1, 4, road=1)
    s0_again, theta_again, p0_again = _situation_road(A, SMALL, 7, 1, 4, road=0)
    assert (s0, theta) == (s0_again, theta_again)
    np.testing.assert_array_equal(p0.heights, p0_again.heights)
    assert not np.allclose(p0.heights, p1.heights)


def test_section_ratios_have_the_gamma_moments() -> None:
    """Ratios of a 100 km profile with 10 m sections (10 000 draws of Gamma(θ, 1/θ), θ = 0.6).

    Mean 1 with SE sqrt(1/(θN)) = 0.013; variance 1/θ = 1.667 with SE
    sqrt((μ₄ − σ⁴)/N), μ₄ = 3(θ + 2)/θ³ = 36.1, i.e. 0.060. Tolerances 4 SE; KS at 2.15/sqrt(N).
    """
    theta = 0.6
    rng = customer_generator(7, 0, 1, 0, STREAM_QUANTITIES["section_ratios"])
    p = generate_profile(1e-4, theta, 100_000.0, rng, section_length_m=10.0)
    r = p.section_ratios
    n = r.size
    assert n == 10_000
    assert abs(r.mean() - 1.0) < 4 * math.sqrt(1 / (theta * n))
    mu4 = 3 * (theta + 2) / theta**3
    assert abs(r.var() - 1 / theta) < 4 * math.sqrt((mu4 - 1 / theta**2) / n)
    assert stats.kstest(r, stats.gamma(theta, scale=1 / theta).cdf).statistic < 2.15 / math.sqrt(n)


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


@pytest.mark.slow  # seconds of one test: the full suite runs it, the quick loop not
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


# Recorded from release edd8a49 (`regenerate_road(A, SMALL-like settings, 7, s, j)` run with that
# release's code on PYTHONPATH): S0, θ and speed exactly, the float64 sum of the heights and one
# height. The FFT's rounding may differ between machines in the last bits of float32, hence the
# 1e-6 relative tolerance on the heights (the float32 step is 6e-8).
_V1_RECORDED = [
    (0, 0, "0x1.08ec09b6cbd69p-14", "0x1.6fd46b35b1e39p+0", "0x1.9fc263f21b087p+4",
     "0x1.4e1f1dba80000p-1", "0x1.8a8a320000000p-10"),
    (3, 7, "0x1.9404ef0e6872ap-17", "0x1.83dedb5d1658ep+0", "0x1.ae5cf257ec0cep+6",
     "-0x1.897df18380000p-4", "0x1.c67ac20000000p-10"),
    (4, 14, "0x1.cd22e80a14d80p-12", "0x1.4759b27292c20p+1", "0x1.5bac0cdce5ebfp+4",
     "-0x1.cbb1565a00000p-1", "0x1.2c530a0000000p-5"),
]  # fmt: skip


def test_version_1_streams_rebuild_the_previous_release_roads() -> None:
    s = CampaignSettings(simulations_per_situation=5, profile_length_km=0.4)
    for c, j, s0_hex, theta_hex, speed_hex, sum_hex, h123_hex in _V1_RECORDED:
        s0, theta, speed, profile = regenerate_road(A, s, 7, c, j, streams=1)
        assert (s0, theta, speed) == tuple(float.fromhex(h) for h in (s0_hex, theta_hex, speed_hex))
        assert float(profile.heights.sum()) == pytest.approx(float.fromhex(sum_hex), rel=1e-6)
        assert profile.heights[123] == pytest.approx(float.fromhex(h123_hex), rel=1e-6)
        # the new streams give another road of the same model
        assert regenerate_road(A, s, 7, c, j)[0] != s0
    with pytest.raises(ValueError, match="streams"):
        regenerate_road(A, s, 7, 0, 0, streams=3)
    with pytest.raises(ValueError, match="one road"):
        regenerate_road(A, s, 7, 0, 0, streams=1, road=1)
