import numpy as np
import pytest

from roadload._population import (
    BootstrapPlan,
    PopulationDraws,
    StreamedBootstrapPlan,
    bootstrap_plan,
    bootstrap_quantile,
    convergence_sizes,
    customer_damage,
    damage_contributions,
    draw_population,
    percentile_interval,
    quantile_key,
    quantile_table,
    streamed_bootstrap_plan,
)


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
