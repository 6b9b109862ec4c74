import tracemalloc

import numpy as np
import pytest

import roadload._population as population_module
from roadload import DEFAULT_VEHICLE, CampaignSettings, reference_region
from roadload._campaign import SimulationBlock
from roadload._population import (
    BOOTSTRAP_STREAM,
    CONVERGENCE_STREAM,
    EXACT_BOOTSTRAP_DRAWS,
    BootstrapPlan,
    OrderStatisticPlan,
    PopulationDraws,
    StreamedBootstrapPlan,
    bootstrap_plan,
    bootstrap_quantile,
    campaign_bootstrap_plan,
    convergence_curve,
    convergence_sizes,
    customer_damage,
    damage_contributions,
    draw_population,
    grouped_bootstrap_quantile,
    grouped_bootstrap_quantiles,
    percentile_interval,
    quantile_key,
    quantile_table,
    stream_generator,
    streamed_bootstrap_plan,
)
from roadload._result import build_result, run_campaign


def test_customer_damage_is_the_usage_weighted_sum() -> None:
    rng = np.random.default_rng(0)
    d = rng.lognormal(size=(6, 15))
    index = np.array([0, 5, 5, 2])
    usage = rng.dirichlet(np.ones(15), size=4)
    got = customer_damage(d, index, usage, scale=1e4)
    want = [1e4 * sum(usage[c, j] * d[index[c], j] for j in range(15)) for c in range(4)]
    assert got == pytest.approx(want, rel=1e-12)


def test_population_draws_are_seeded_and_in_range() -> None:
    mean = np.full(15, 100 / 15)
    a = draw_population(5, 300, "dirichlet", mean, concentration=20.0)
    b = draw_population(5, 300, "dirichlet", mean, concentration=20.0)
    c = draw_population(6, 300, "dirichlet", mean, concentration=20.0)
    assert np.array_equal(a.assignment, b.assignment) and np.array_equal(a.usage, b.usage)
    assert not np.array_equal(a.assignment, c.assignment)
    idx = a.simulation_index(7)
    assert idx.min() >= 0 and idx.max() <= 6
    # every simulated customer is used about M/N times
    assert np.bincount(idx, minlength=7).min() > 20


def test_first_n_simulated_customers_nest() -> None:
    draws = PopulationDraws(assignment=np.array([0.0, 0.49, 0.5, 0.99]), usage=np.ones((4, 15)))
    assert draws.simulation_index(2).tolist() == [0, 0, 1, 1]
    assert draws.simulation_index(100).tolist() == [0, 49, 50, 99]


def test_quantile_keys_and_numpy_linear_interpolation() -> None:
    assert quantile_key(0.1) == "0.1" and quantile_key(0.99) == "0.99"
    table = quantile_table(np.arange(101.0))
    assert table == {"0.01": 1.0, "0.1": 10.0, "0.5": 50.0, "0.9": 90.0, "0.99": 99.0}


def test_bootstrap_is_degenerate_without_variability() -> None:
    d = np.ones((10, 15))
    usage = np.full((50, 15), 1 / 15)
    plan = BootstrapPlan.draw(10, 50, 100, np.random.default_rng(1))
    reps = bootstrap_quantile(d, np.zeros(50, dtype=np.int64), usage, 2.0, 0.9, plan)
    assert reps == pytest.approx(2.0)


def test_same_seed_and_sizes_give_the_same_plan() -> None:
    a, b = bootstrap_plan(3, 20, 100, 50), bootstrap_plan(3, 20, 100, 50)
    assert np.array_equal(a.simulated, b.simulated) and np.array_equal(a.customers, b.customers)
    assert not np.array_equal(a.customers, bootstrap_plan(4, 20, 100, 50).customers)


def test_interval_coverage_of_the_median() -> None:
    """The percentile interval covers the true population median about as often as it says.

    Simulated damages are lognormal(0, 1) and usage is uniform, so a virtual customer's damage
    is the mean of a row: the population median is that of the row means of an infinite
    sample, computed here from 200 000 rows. 120 repetitions of N = 40, M = 400: a 95 %
    interval's coverage has a binomial SE of 2 %; the bootstrap of a median from 40 draws
    undercovers a little, so [0.85, 1.0] fails only for a broken interval.
    """
    rng = np.random.default_rng(11)
    truth = np.median(rng.lognormal(size=(200_000, 15)).mean(axis=1))
    hits = 0
    for _ in range(120):
        d = rng.lognormal(size=(40, 15))
        draws = PopulationDraws(assignment=rng.random(400), usage=np.full((400, 15), 1 / 15))
        index = draws.simulation_index(40)
        est = float(np.median(customer_damage(d, index, draws.usage, 1.0)))
        plan = BootstrapPlan.draw(40, 400, 200, rng)
        iv = percentile_interval(
            est, bootstrap_quantile(d, index, draws.usage, 1.0, 0.5, plan), 0.95
        )
        hits += iv.low <= truth <= iv.high
    assert 0.85 <= hits / 120 <= 1.0


def test_convergence_sizes() -> None:
    assert convergence_sizes(1) == [1]
    s = convergence_sizes(50)
    assert s[0] == 2 and s[-1] == 50 and s == sorted(set(s))


def test_contributions_sum_to_one() -> None:
    d = np.arange(1.0, 31.0).reshape(2, 15)
    share = damage_contributions(d, np.array([0, 1, 1]), np.full((3, 15), 1 / 15))
    assert share.sum() == pytest.approx(1.0)
    assert share[-1] > share[0]


def test_bootstrap_replicate_is_the_resampled_population_quantile() -> None:
    """The fast path (a gather in G = usage @ d.T) equals the definition, replicate by replicate."""
    rng = np.random.default_rng(5)
    d = rng.lognormal(size=(9, 15))
    draws = PopulationDraws(assignment=rng.random(70), usage=rng.dirichlet(np.ones(15), size=70))
    index = draws.simulation_index(9)
    plan = BootstrapPlan.draw(9, 70, 25, rng)
    reps = bootstrap_quantile(d, index, draws.usage, 3.0, 0.9, plan)
    for b in range(plan.replicates):
        c = plan.customers[b]
        s = plan.simulated[b][index[c]]
        want = np.quantile(3.0 * (draws.usage[c] * d[s]).sum(axis=1), 0.9)
        assert reps[b] == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize(
    ("n", "m", "b", "block_draws"),
    [(7, 13, 33, 65), (1, 5, 11, 10), (50, 2000, 101, 14_000), (3, 1001, 9, 1)],
)
def test_a_streamed_plan_draws_the_plan_block_by_block(
    n: int, m: int, b: int, block_draws: int
) -> None:
    # Odd sizes and blocks, a block of one replicate, N = 1 (no draws at all for it): the
    # blocks hold exactly the rows of the whole plan, drawn from the same stream.
    whole = bootstrap_plan(9, n, m, b)
    streamed = StreamedBootstrapPlan(9, n, m, b, block_draws=block_draws)
    blocks = list(streamed.blocks())
    assert len(blocks) == -(-b // streamed.block_replicates()) and len(blocks) > 1
    assert max(part.customers.size for part in blocks) <= max(block_draws, m)
    assert np.array_equal(np.vstack([p.simulated for p in blocks]), whole.simulated)
    assert np.array_equal(np.vstack([p.customers for p in blocks]), whole.customers)
    assert np.array_equal(np.vstack([p.customers for p in streamed.blocks()]), whole.customers)


def test_a_streamed_plan_gives_the_same_replicates_bit_for_bit() -> None:
    rng = np.random.default_rng(4)
    n, m, b = 12, 700, 150
    d = rng.lognormal(size=(n, 15))
    draws = draw_population(3, m, "dirichlet", np.full(15, 100 / 15), concentration=20.0)
    index = draws.simulation_index(n)
    whole = bootstrap_quantile(d, index, draws.usage, 1e4, 0.99, bootstrap_plan(3, n, m, b))
    streamed = streamed_bootstrap_plan(3, n, m, b)
    assert streamed == StreamedBootstrapPlan(3, n, m, b)
    small_blocks = StreamedBootstrapPlan(3, n, m, b, block_draws=3 * m)
    for plan in (streamed, small_blocks):
        got = bootstrap_quantile(d, index, draws.usage, 1e4, 0.99, plan)
        assert got.tobytes() == whole.tobytes()


# -- the order-statistic bootstrap (large populations) ----------------------------------------
def _population(n: int, m: int, seed: int = 1) -> tuple[np.ndarray, PopulationDraws, np.ndarray]:
    # Lognormal damages with a spread like the campaigns' (σ = 2: decades between roads).
    d = np.random.default_rng(seed).lognormal(0.0, 2.0, size=(n, 15))
    draws = draw_population(seed, m, "dirichlet", np.full(15, 100 / 15), concentration=20.0)
    return d, draws, draws.simulation_index(n)


def test_order_statistic_plan_shares_the_simulated_map_of_the_exact_plan() -> None:
    n, m, b, q = 7, 300, 40, 0.9
    plan = OrderStatisticPlan.draw(n, m, q, b, stream_generator(2, BOOTSTRAP_STREAM, n, m))
    assert np.array_equal(plan.simulated, bootstrap_plan(2, n, m, b).simulated)
    assert plan.ranks.shape == (b, 2) and (plan.ranks[:, 0] <= plan.ranks[:, 1]).all()
    assert plan.ranks.min() >= 1 and plan.ranks.max() <= m
    assert plan.weight == pytest.approx((m - 1) * q - np.floor((m - 1) * q))
    # the budget picks the plan: customer by customer up to it, ranks above
    assert isinstance(campaign_bootstrap_plan(2, n, 1000, 10, q), StreamedBootstrapPlan)
    big = campaign_bootstrap_plan(2, n, EXACT_BOOTSTRAP_DRAWS, 10, q)
    same = campaign_bootstrap_plan(2, n, EXACT_BOOTSTRAP_DRAWS, 10, q)
    assert isinstance(big, OrderStatisticPlan) and isinstance(same, OrderStatisticPlan)
    assert np.array_equal(big.ranks, same.ranks) and np.array_equal(big.simulated, same.simulated)


def test_ranks_have_the_distribution_of_a_resampled_order_statistic() -> None:
    """The rank of the k-th smallest of M draws with replacement among M values, drawn directly.

    Brute force: 4 000 resamples of M = 60 indices, the rank (in the original order) of their
    k-th smallest. Both samples' rank means agree to within 4 standard errors, and their
    distributions by a two-sample KS test at 1 % (each fails by chance in < 1 % of seeds).
    """
    from scipy import stats

    m, q, b = 60, 0.9, 4000
    rng = np.random.default_rng(8)
    plan = OrderStatisticPlan.draw(3, m, q, b, rng)
    k = int(np.floor((m - 1) * q)) + 1
    brute = np.sort(rng.integers(0, m, size=(b, m)), axis=1)[:, k - 1 : k + 1] + 1
    for i in range(2):
        got, want = plan.ranks[:, i].astype(float), brute[:, i].astype(float)
        se = np.sqrt(got.var() / b + want.var() / b)
        assert abs(got.mean() - want.mean()) < 4 * se
        assert stats.ks_2samp(got, want).pvalue > 0.01


def test_grouped_replicates_are_the_mapped_populations_order_statistics() -> None:
    """Replicate by replicate, the histogram read equals the sorted mapped population's values.

    The histogram puts each value at most one bin from where it is; the window spans the
    replicates' values plus the locator's margin (a few times their spread) over 1 024 bins, so
    1 % of the replicates' spread is a loose bound that a wrong group, target or rank (errors of
    the order of the spread) still breaks.
    """
    n, m, b, q = 12, 6000, 150, 0.99
    d, draws, index = _population(n, m)
    plan = OrderStatisticPlan.draw(n, m, q, b, np.random.default_rng(3))
    got = grouped_bootstrap_quantile(d, index, draws.usage, 1e4, plan)
    g = 1e4 * (draws.usage @ d.T)
    want = np.empty(b)
    for r in range(b):
        v = np.sort(g[np.arange(m), plan.simulated[r][index]])
        want[r] = (1 - plan.weight) * v[plan.ranks[r, 0] - 1] + plan.weight * v[
            plan.ranks[r, 1] - 1
        ]
    assert np.abs(got - want).max() <= 0.01 * (want.max() - want.min())


def test_a_window_too_narrow_is_widened() -> None:
    # The locator sees only its first customers; with one of them the window misses most
    # replicates, which must then be found by widening, not clipped to the window.
    n, m, b, q = 6, 3000, 60, 0.5
    d, draws, index = _population(n, m, seed=4)
    plan = OrderStatisticPlan.draw(n, m, q, b, np.random.default_rng(5))
    reference = grouped_bootstrap_quantile(d, index, draws.usage, 1.0, plan)
    original = population_module.LOCATOR_CUSTOMERS
    population_module.LOCATOR_CUSTOMERS = 1
    try:
        narrow = grouped_bootstrap_quantile(d, index, draws.usage, 1.0, plan)
    finally:
        population_module.LOCATOR_CUSTOMERS = original
    spread = reference.max() - reference.min()
    assert np.abs(narrow - reference).max() <= 0.01 * spread


def test_populations_counted_together_give_each_ones_replicates() -> None:
    # The convergence curve counts its populations (first n simulated customers) in one pass.
    n, m, b, q = 11, 25_000, 60, 0.99
    d, draws, _ = _population(n, m, seed=10)
    rng = np.random.default_rng(4)
    plans = [OrderStatisticPlan.draw(k, m, q, b, rng) for k in (2, 5, 11)]
    together = grouped_bootstrap_quantiles(d, draws, 1e4, plans)
    for plan, got in zip(plans, together, strict=True):
        k = plan.simulated.shape[1]
        alone = grouped_bootstrap_quantile(d[:k], draws.simulation_index(k), draws.usage, 1e4, plan)
        assert got.tobytes() == alone.tobytes()


def test_grouped_replicates_are_independent_of_the_threads() -> None:
    # Threads count disjoint targets into integer cells: the same counts, the same numbers.
    n, m, b, q = 9, 30_000, 80, 0.9
    d, draws, index = _population(n, m, seed=9)
    plan = OrderStatisticPlan.draw(n, m, q, b, np.random.default_rng(2))
    original = population_module.POPULATION_THREADS
    try:
        population_module.POPULATION_THREADS = 1
        one = grouped_bootstrap_quantile(d, index, draws.usage, 1e4, plan)
        population_module.POPULATION_THREADS = 3
        three = grouped_bootstrap_quantile(d, index, draws.usage, 1e4, plan)
    finally:
        population_module.POPULATION_THREADS = original
    assert one.tobytes() == three.tobytes()


def test_cheap_interval_equals_the_exact_one_within_monte_carlo_error() -> None:
    """At M = 5 000 (both run), the two bootstraps give the same interval.

    Each bootstrap is run with 8 plans (seeds); the spread of an endpoint over the seeds is its
    Monte-Carlo error (σ-draws and customer draws of B = 1 000 replicates). The mean endpoints
    of the two methods must agree within 4 standard errors of the difference of means: a
    method whose interval differs by more than its own noise fails.
    """
    n, m, b, q = 20, 5000, 1000, 0.99
    d, draws, index = _population(n, m, seed=6)
    seeds = range(8)
    exact, cheap = [], []
    estimate = float(np.quantile(customer_damage(d, index, draws.usage, 1e4), q))
    for seed in seeds:
        whole = streamed_bootstrap_plan(seed, n, m, b)
        reps = bootstrap_quantile(d, index, draws.usage, 1e4, q, whole)
        exact.append(percentile_interval(estimate, reps, 0.95))
        ranked = OrderStatisticPlan.draw(n, m, q, b, stream_generator(seed, BOOTSTRAP_STREAM, n, m))
        reps = bootstrap_quantile(d, index, draws.usage, 1e4, q, ranked)
        cheap.append(percentile_interval(estimate, reps, 0.95))
    for end in ("low", "high"):
        e = np.array([getattr(iv, end) for iv in exact])
        c = np.array([getattr(iv, end) for iv in cheap])
        se = np.sqrt(e.var(ddof=1) / len(e) + c.var(ddof=1) / len(c))
        assert abs(e.mean() - c.mean()) < 4 * se, (end, e.mean(), c.mean(), se)


def test_grouped_bootstrap_memory_does_not_grow_with_the_replicates() -> None:
    n, m, q = 10, 40_000, 0.99
    d, draws, index = _population(n, m, seed=7)

    def peak(b: int) -> int:
        plan = OrderStatisticPlan.draw(n, m, q, b, np.random.default_rng(1))
        tracemalloc.start()
        try:
            grouped_bootstrap_quantile(d, index, draws.usage, 1.0, plan)
            return tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()

    small, large = peak(1000), peak(10_000)
    # 10 × the replicates (both above one block of replicates): only the (B,) result and
    # per-replicate bookkeeping grow (≈ 0.5 MB); a replicate × customer array would be 3.2 GB.
    assert large < 1.2 * small + 1_000_000, (small, large)


def test_customer_damage_is_independent_of_the_block_size() -> None:
    d, draws, index = _population(9, 5000)
    whole = customer_damage(d, index, draws.usage, 1e4)
    original = population_module.CUSTOMER_BLOCK
    population_module.CUSTOMER_BLOCK = 7
    try:
        blocked = customer_damage(d, index, draws.usage, 1e4)
    finally:
        population_module.CUSTOMER_BLOCK = original
    assert blocked.tobytes() == whole.tobytes()


def test_convergence_curve_above_the_budget_keeps_exact_estimates() -> None:
    n, m = 12, 10_000  # points × 200 replicates × 10 000 > EXACT_BOOTSTRAP_DRAWS: ranks
    assert len(convergence_sizes(n)) * 200 * m > EXACT_BOOTSTRAP_DRAWS
    d, draws, _ = _population(n, m, seed=2)
    rows = convergence_curve(
        d, draws, 1e4, 0.99, 200, 0.95, stream_generator(3, CONVERGENCE_STREAM), progress=None
    )
    again = convergence_curve(
        d, draws, 1e4, 0.99, 200, 0.95, stream_generator(3, CONVERGENCE_STREAM)
    )
    assert rows == again
    for row in rows:
        k = int(row["n"])
        damage = customer_damage(d[:k], draws.simulation_index(k), draws.usage, 1e4)
        assert row["estimate"] == float(np.quantile(damage, 0.99))
        assert row["low"] <= row["high"]
    assert rows[-1]["low"] < rows[-1]["estimate"] < rows[-1]["high"]
    assert [int(r["n"]) for r in rows] == convergence_sizes(n)


# -- build_result at large M, and its progress ----------------------------------------------
A = reference_region("A")


def _block(n: int, seed: int = 0) -> SimulationBlock:
    rng = np.random.default_rng(seed)
    shape = (n, 15)
    return SimulationBlock(
        indices=np.arange(n, dtype=np.int64),
        damage={
            "sprung_acceleration": rng.lognormal(0.0, 2.0, size=shape),
            "unsprung_acceleration": rng.lognormal(1.0, 1.5, size=shape),
        },
        s0=rng.random(shape),
        theta=rng.random(shape),
        speed_kmh=50 + rng.random(shape),
    )


def _settings(n: int, m: int, b: int) -> CampaignSettings:
    return CampaignSettings(
        simulations_per_situation=n, virtual_customers=m, bootstrap_replicates=b
    ).resolved(surveyed_customers=A.surveyed_customers, has_survey_rows=A.survey_rows is not None)


def test_build_result_above_the_budget() -> None:
    n, m, b = 10, 60_000, 200  # the design interval and the convergence curve: both ranks
    assert b * m > EXACT_BOOTSTRAP_DRAWS
    settings, block = _settings(n, m, b), _block(n)
    result = build_result(A, DEFAULT_VEHICLE, settings, 5, block)
    again = build_result(A, DEFAULT_VEHICLE, settings, 5, block)
    q = settings.design_quantile
    scale = settings.mileage_km / settings.profile_length_km
    index = result.customer_simulation
    for c, d in block.damage.items():
        damage = customer_damage(d, index, result.population.usage, scale)
        assert result.customers[c].tobytes() == damage.tobytes()
        iv = result.design_quantile_interval[c]
        assert iv.estimate == float(np.quantile(damage, q))  # the estimate is exact
        plan = campaign_bootstrap_plan(5, n, m, b, q)
        reps = bootstrap_quantile(d, index, result.population.usage, scale, q, plan)
        assert iv == percentile_interval(iv.estimate, reps, settings.confidence_level)
        assert iv.low < iv.estimate < iv.high
        assert again.design_quantile_interval[c] == iv
        assert again.convergence[c] == result.convergence[c]


def test_build_result_below_the_budget_keeps_the_exact_bootstrap() -> None:
    n, m, b = 6, 400, 100
    settings, block = _settings(n, m, b), _block(n, seed=3)
    result = build_result(A, DEFAULT_VEHICLE, settings, 8, block)
    q, scale = settings.design_quantile, settings.mileage_km / settings.profile_length_km
    d = block.damage["sprung_acceleration"]
    plan = bootstrap_plan(8, n, m, b)  # today's plan, all of it at once
    reps = bootstrap_quantile(
        d, result.customer_simulation, result.population.usage, scale, q, plan
    )
    iv = result.design_quantile_interval["sprung_acceleration"]
    assert iv == percentile_interval(iv.estimate, reps, settings.confidence_level)
    # and the convergence curve: one BootstrapPlan per point, drawn in turn from its stream
    rng = stream_generator(8, CONVERGENCE_STREAM)
    for row in result.convergence["sprung_acceleration"]:
        k = int(row["n"])
        index = result.population.simulation_index(k)
        reps = bootstrap_quantile(
            d[:k], index, result.population.usage, scale, q, BootstrapPlan.draw(k, m, 200, rng)
        )
        # rel 1e-12: the interval's α = 1 − 0.95 is 0.05 to the last bit only
        assert (row["low"], row["high"]) == pytest.approx(
            tuple(np.quantile(reps, [0.025, 0.975])), rel=1e-12
        )


def test_build_result_reports_the_population_stage() -> None:
    n = 5
    calls: list[tuple[str, int, int]] = []
    build_result(
        A,
        DEFAULT_VEHICLE,
        _settings(n, 500, 20),
        1,
        _block(n),
        population_progress=lambda stage, done, total: calls.append((stage, done, total)),
    )
    total = 1 + 2 * (2 + len(convergence_sizes(n)))
    assert [c[1] for c in calls] == list(range(1, total + 1))
    assert {c[2] for c in calls} == {total}
    stages = [c[0] for c in calls]
    assert stages[0] == "usage" and stages[-1] == "convergence"
    assert stages.count("damage") == 2 and stages.count("bootstrap") == 2
    assert stages.count("convergence") == 2 * len(convergence_sizes(n))


def test_run_campaign_passes_both_progress_callbacks() -> None:
    settings = CampaignSettings(
        simulations_per_situation=2,
        profile_length_km=0.2,
        virtual_customers=50,
        bootstrap_replicates=20,
    )
    profiles: list[int] = []
    stages: list[str] = []
    run_campaign(
        A,
        DEFAULT_VEHICLE,
        settings,
        3,
        progress=profiles.append,
        population_progress=lambda stage, done, total: stages.append(stage),
    )
    assert sum(profiles) == 2 * 15
    assert stages[0] == "usage" and stages[-1] == "convergence"
