"""Virtual-customer population, its quantiles and their bootstrap intervals (METHOD.md §7).

Customer c takes a simulated customer s_c and a usage vector p_c, and its damage at the target
mileage is ``D_c = Σ_j p_cj · (mileage / L) · d[s_c, j]`` (damage scales with distance).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from roadload._usage import draw_usage

POPULATION_STREAM = 1
"""Spawn key of the population draws (customer assignment and usage)."""
BOOTSTRAP_STREAM = 2
"""Spawn key of the bootstrap resampling of the design quantile (and of comparisons)."""
CONVERGENCE_STREAM = 3
"""Spawn key of the bootstrap behind the convergence curve."""

BLOCK_DRAWS = 2_000_000
"""Resampling indices a bootstrap holds at once (16 MB of int64), per kind: a block of
replicates is at most this many simulated or virtual customers."""

TABLE_QUANTILES: tuple[float, ...] = (0.01, 0.10, 0.50, 0.90, 0.99)
"""Population quantiles listed in quantile and life tables."""


def quantile_key(q: float) -> str:
    """Return the JSON key of a quantile: ``0.1 -> "0.1"``, ``0.99 -> "0.99"``."""
    return repr(float(q))


def stream_generator(seed: int, stream: int, *extra: int) -> np.random.Generator:
    """Return the generator of a campaign-level stream (population, bootstrap)."""
    ss = np.random.SeedSequence(seed, spawn_key=(stream, *extra))
    return np.random.Generator(np.random.PCG64(ss))


@dataclass(frozen=True)
class PopulationDraws:
    """The random part of a population: who drives what, and how much of it.

    Attributes
    ----------
    assignment : numpy.ndarray, shape (M,)
        Uniform numbers in [0, 1); customer c drives simulated customer
        ``floor(assignment[c] · N)``. Kept as uniforms so that the first n < N simulated
        customers give a consistent population for the convergence curve.
    usage : numpy.ndarray, shape (M, 15)
        Usage shares as fractions (rows sum to 1).
    """

    assignment: npt.NDArray[np.float64]
    usage: npt.NDArray[np.float64]

    def simulation_index(self, n_simulated: int) -> npt.NDArray[np.int64]:
        """Return s_c for a campaign of ``n_simulated`` simulated customers."""
        idx = np.floor(self.assignment * n_simulated).astype(np.int64)
        return np.minimum(idx, n_simulated - 1)


def draw_population(
    seed: int,
    n_customers: int,
    usage_model: str,
    usage_mean_percent: npt.ArrayLike,
    *,
    concentration: float,
    survey_rows: npt.ArrayLike | None = None,
) -> PopulationDraws:
    """Draw the M virtual customers of a campaign from its own stream of ``seed``.

    Parameters
    ----------
    seed : int
        Campaign seed.
    n_customers : int
        M.
    usage_model : {"dirichlet", "survey"}
        See `roadload.draw_usage`.
    usage_mean_percent : array_like, shape (15,)
        Mean usage table, percent.
    concentration : float
        α₀ of the Dirichlet model.
    survey_rows : array_like, optional
        Individual survey answers, percent (``survey`` model).
    """
    rng = stream_generator(seed, POPULATION_STREAM)
    assignment = rng.random(n_customers)
    usage = draw_usage(
        usage_model,
        usage_mean_percent,
        n_customers,
        rng,
        concentration=concentration,
        survey_rows=survey_rows,
    )
    return PopulationDraws(assignment=assignment, usage=usage)


def customer_damage(
    simulations: npt.NDArray[np.float64],
    simulation_index: npt.NDArray[np.int64],
    usage: npt.NDArray[np.float64],
    scale: float,
) -> npt.NDArray[np.float64]:
    """Return every virtual customer's damage at the target mileage.

    Parameters
    ----------
    simulations : numpy.ndarray, shape (N, 15)
        Pseudo-damage of one profile of length L per simulated customer and situation.
    simulation_index : numpy.ndarray of int, shape (M,)
        s_c of each virtual customer.
    usage : numpy.ndarray, shape (M, 15)
        Usage fractions.
    scale : float
        mileage / L (both in km).

    Returns
    -------
    numpy.ndarray, shape (M,)
    """
    damage: npt.NDArray[np.float64] = scale * np.einsum(
        "cj,cj->c", usage, simulations[simulation_index]
    )
    return damage


def quantile_table(
    damages: npt.ArrayLike, quantiles: Sequence[float] = TABLE_QUANTILES
) -> dict[str, float]:
    """Return the damage quantiles (numpy's default linear interpolation) by `quantile_key`."""
    values = np.quantile(np.asarray(damages, dtype=np.float64), list(quantiles))
    return {quantile_key(q): float(v) for q, v in zip(quantiles, values, strict=True)}


@dataclass(frozen=True)
class BootstrapPlan:
    """Resampling indices shared by every population a bootstrap compares.

    Attributes
    ----------
    simulated : numpy.ndarray of int, shape (B, N)
        Replicate b replaces simulated customer s by ``simulated[b, s]``.
    customers : numpy.ndarray of int, shape (B, M)
        Replicate b's virtual customers are ``customers[b]`` (with replacement).
    """

    simulated: npt.NDArray[np.int64]
    customers: npt.NDArray[np.int64]

    @property
    def replicates(self) -> int:
        """Number of replicates B."""
        return int(self.simulated.shape[0])

    @classmethod
    def draw(
        cls, n_simulated: int, n_customers: int, replicates: int, rng: np.random.Generator
    ) -> BootstrapPlan:
        """Draw a plan: both the simulated and the virtual customers are resampled."""
        return cls(
            simulated=rng.integers(0, n_simulated, size=(replicates, n_simulated)),
            customers=rng.integers(0, n_customers, size=(replicates, n_customers)),
        )


@dataclass(frozen=True)
class StreamedBootstrapPlan:
    """The plan of `bootstrap_plan`, drawn block by block of replicates whenever it is used.

    `blocks` yields exactly the rows `bootstrap_plan` would hold, from the same stream in the
    same order, so a bootstrap over it gives the same numbers; but at most a block of them is
    in memory, whatever ``replicates × n_customers`` is (the whole plan of 10⁵ replicates of
    10⁵ customers would be 80 GB).

    Attributes
    ----------
    seed, n_simulated, n_customers, replicates : int
        As for `bootstrap_plan`.
    block_draws : int
        At most this many indices of each kind per block (at least one replicate).
    """

    seed: int
    n_simulated: int
    n_customers: int
    replicates: int
    block_draws: int = BLOCK_DRAWS

    def block_replicates(self) -> int:
        """Return the replicates of one block."""
        return max(1, self.block_draws // max(1, self.n_simulated, self.n_customers))

    def blocks(self) -> Iterator[BootstrapPlan]:
        """Yield the plan's rows in blocks of `block_replicates`, in order.

        Notes
        -----
        `BootstrapPlan.draw` takes all B × N simulated indices from the stream, then all
        B × M customer indices. Bounded integers are drawn one after another from the
        stream (rejection sampling, the generator keeping any half-used word in its state),
        so drawing them in consecutive blocks gives the same sequence. Two generators
        follow the two parts: one from the stream's start, one moved past the simulated
        part by drawing (and dropping) it block by block first.
        """
        key = (self.n_simulated, self.n_customers)
        rows = self.block_replicates()
        sizes = [min(rows, self.replicates - start) for start in range(0, self.replicates, rows)]
        simulated = stream_generator(self.seed, BOOTSTRAP_STREAM, *key)
        customers = stream_generator(self.seed, BOOTSTRAP_STREAM, *key)
        for size in sizes:
            customers.integers(0, self.n_simulated, size=(size, self.n_simulated))
        for size in sizes:
            yield BootstrapPlan(
                simulated=simulated.integers(0, self.n_simulated, size=(size, self.n_simulated)),
                customers=customers.integers(0, self.n_customers, size=(size, self.n_customers)),
            )


def streamed_bootstrap_plan(
    seed: int, n_simulated: int, n_customers: int, replicates: int
) -> StreamedBootstrapPlan:
    """Return `bootstrap_plan` of these arguments as a plan drawn in blocks when used."""
    return StreamedBootstrapPlan(seed, n_simulated, n_customers, replicates)


def bootstrap_quantile(
    simulations: npt.NDArray[np.float64],
    simulation_index: npt.NDArray[np.int64],
    usage: npt.NDArray[np.float64],
    scale: float,
    quantile: float,
    plan: BootstrapPlan | StreamedBootstrapPlan,
) -> npt.NDArray[np.float64]:
    """Return the population damage quantile of every bootstrap replicate.

    Notes
    -----
    Replicate b keeps the population's structure — customer c drives simulated customer s_c with
    usage p_c — but draws the M customers again with replacement and maps every simulated
    customer through a resample of the N simulated ones. Both sources of sampling error (few
    simulated roads, a finite population) are thus in the interval. Using the same plan for two
    campaigns run with the same seed gives a *paired* bootstrap (common random numbers).
    """
    # G[c, s] is what customer c's usage would give on simulated customer s's roads: one small
    # matrix product, after which a replicate is a gather of M entries instead of M × 15.
    g = scale * (usage @ simulations.T)
    out = np.empty(plan.replicates)
    # Each replicate's quantile depends on its own row only, so how the rows are blocked (to
    # bound the (B, M) temporaries, or as a streamed plan draws them) changes no number.
    if isinstance(plan, StreamedBootstrapPlan):
        blocks: Iterator[BootstrapPlan] = plan.blocks()
    else:
        block = max(1, BLOCK_DRAWS // max(1, plan.customers.shape[1]))
        blocks = (
            BootstrapPlan(
                plan.simulated[start : start + block], plan.customers[start : start + block]
            )
            for start in range(0, plan.replicates, block)
        )
    start = 0
    for part in blocks:
        rows = part.customers
        sims = np.take_along_axis(part.simulated, simulation_index[rows], axis=1)
        out[start : start + rows.shape[0]] = np.quantile(g[rows, sims], quantile, axis=1)
        start += rows.shape[0]
    return out


@dataclass(frozen=True)
class Interval:
    """A bootstrap percentile interval.

    Attributes
    ----------
    estimate : float
        The statistic on the full sample.
    low, high : float
        Interval bounds.
    confidence_level : float
        Two-sided level, e.g. 0.95.
    """

    estimate: float
    low: float
    high: float
    confidence_level: float

    def to_dict(self) -> dict[str, float]:
        """Return the interval as a JSON-ready mapping."""
        return {
            "estimate": self.estimate,
            "low": self.low,
            "high": self.high,
            "confidence_level": self.confidence_level,
        }


def bootstrap_plan(seed: int, n_simulated: int, n_customers: int, replicates: int) -> BootstrapPlan:
    """Return the bootstrap plan of a campaign with this seed and these sizes.

    Two campaigns with the same seed and sizes get the same plan, hence a paired bootstrap:
    they share their random streams (same roads and speeds for a vehicle variant), so their
    sampling errors are correlated and must be resampled together.
    """
    rng = stream_generator(seed, BOOTSTRAP_STREAM, n_simulated, n_customers)
    return BootstrapPlan.draw(n_simulated, n_customers, replicates, rng)


def percentile_interval(
    estimate: float, replicates: npt.ArrayLike, confidence_level: float
) -> Interval:
    """Return the percentile interval of bootstrap ``replicates`` around ``estimate``."""
    alpha = 1.0 - confidence_level
    low, high = np.quantile(np.asarray(replicates, dtype=np.float64), [alpha / 2, 1 - alpha / 2])
    return Interval(float(estimate), float(low), float(high), confidence_level)


def convergence_sizes(n_simulated: int, points: int = 8) -> list[int]:
    """Return the numbers of simulated customers at which the convergence curve is evaluated."""
    if n_simulated <= 2:
        return [n_simulated]
    sizes = np.unique(np.round(np.geomspace(2, n_simulated, points)).astype(int))
    return [int(v) for v in sizes]


def convergence_curve(
    simulations: npt.NDArray[np.float64],
    draws: PopulationDraws,
    scale: float,
    quantile: float,
    replicates: int,
    confidence_level: float,
    rng: np.random.Generator,
) -> list[dict[str, float]]:
    """Return the design quantile and its interval against the number of simulated customers.

    The population with n simulated customers uses the first n of them and the same
    virtual-customer draws, so the curve shows how the estimate settles as N grows.
    """
    n_total, m = simulations.shape[0], draws.usage.shape[0]
    rows = []
    for n in convergence_sizes(n_total):
        sub = simulations[:n]
        index = draws.simulation_index(n)
        estimate = float(np.quantile(customer_damage(sub, index, draws.usage, scale), quantile))
        plan = BootstrapPlan.draw(n, m, replicates, rng)
        reps = bootstrap_quantile(sub, index, draws.usage, scale, quantile, plan)
        iv = percentile_interval(estimate, reps, confidence_level)
        rows.append({"n": float(n), "estimate": iv.estimate, "low": iv.low, "high": iv.high})
    return rows


def damage_contributions(
    simulations: npt.NDArray[np.float64],
    simulation_index: npt.NDArray[np.int64],
    usage: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """Return each situation's share of the population's total damage (sums to 1), shape (15,)."""
    per: npt.NDArray[np.float64] = (usage * simulations[simulation_index]).sum(axis=0)
    total = per.sum()
    return per / total if total > 0 else per
