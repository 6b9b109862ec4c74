"""Virtual-customer population, its quantiles and their bootstrap intervals (METHOD.md §7).

Customer c takes a simulated customer s_c and a usage vector p_c, and its damage at the target
mileage is ``D_c = Σ_j p_cj · (mileage / L) · d[s_c, j]`` (damage scales with distance).
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from roadload._jit import njit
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

EXACT_BOOTSTRAP_DRAWS = 10_000_000
"""Largest replicates × virtual customers a campaign's bootstrap resamples one customer at a time
(`BootstrapPlan`); above it the virtual-customer stage is drawn as order-statistic ranks
(`OrderStatisticPlan`), which has the same distribution and costs nothing per customer."""

CUSTOMER_BLOCK = 1 << 16
"""Virtual customers whose damage `customer_damage` gathers at once (a (block, 15) array)."""

HISTOGRAM_CELLS = 1 << 22
"""Count cells of the histograms behind one `OrderStatisticPlan` bootstrap (N² × bins, int32):
sets the bins, at most `HISTOGRAM_BINS`' upper value (16 MB at N = 64)."""

HISTOGRAM_BINS = (16, 1024)
"""Fewest and most bins of a window's histogram (the window spans the replicates)."""

POPULATION_THREADS = min(4, os.cpu_count() or 1)
"""Threads that count the histograms of an `OrderStatisticPlan` bootstrap (no effect on numbers)."""

LOCATOR_CUSTOMERS = 20_000
"""First virtual customers from which the window of the replicates is located."""

LOCATOR_BINS = 512
"""Logarithmic bins of the locating histogram."""

LOCATOR_MARGIN_SD = 6.0
"""Margin of the located window, in binomial standard deviations of the locator's ranks."""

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
    damage = np.empty(simulation_index.shape[0])
    # Row by row the same sum whatever the block; blocks bound the (block, 15) gather.
    for start in range(0, damage.size, CUSTOMER_BLOCK):
        part = slice(start, start + CUSTOMER_BLOCK)
        damage[part] = scale * np.einsum(
            "cj,cj->c", usage[part], simulations[simulation_index[part]]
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
    plan: BootstrapPlan | StreamedBootstrapPlan | OrderStatisticPlan,
) -> npt.NDArray[np.float64]:
    """Return the population damage quantile of every bootstrap replicate.

    Notes
    -----
    Replicate b keeps the population's structure — customer c drives simulated customer s_c with
    usage p_c — but draws the M customers again with replacement and maps every simulated
    customer through a resample of the N simulated ones. Both sources of sampling error (few
    simulated roads, a finite population) are thus in the interval. Using the same plan for two
    campaigns run with the same seed gives a *paired* bootstrap (common random numbers).
    An `OrderStatisticPlan` (drawn for ``quantile``) draws the customers' stage as ranks and is
    evaluated by `grouped_bootstrap_quantile`.
    """
    if isinstance(plan, OrderStatisticPlan):
        if plan.quantile != quantile:
            raise ValueError(f"the plan's ranks are for quantile {plan.quantile}, not {quantile}")
        return grouped_bootstrap_quantile(simulations, simulation_index, usage, scale, plan)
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


@dataclass(frozen=True, eq=False)  # arrays: compare their fields
class OrderStatisticPlan:
    """A bootstrap plan whose virtual-customer stage is drawn as order-statistic ranks.

    Replicate b maps simulated customer s to ``simulated[b, s]`` exactly as a `BootstrapPlan`
    does. Its M virtual customers are not drawn one by one: a quantile of the resampled
    population reads only two of its order statistics, and their ranks in the mapped population
    are drawn directly (see Notes). The replicate's quantile has the same distribution as under
    the customer-by-customer resampling, at a cost independent of M.

    Attributes
    ----------
    simulated : numpy.ndarray of int, shape (B, N)
        Replicate b replaces simulated customer s by ``simulated[b, s]``.
    ranks : numpy.ndarray of int, shape (B, 2)
        1-based ranks, in replicate b's mapped population, of the two order statistics that
        numpy's linear interpolation reads; ``ranks[b, 0] <= ranks[b, 1]``.
    weight : float
        Weight of the second order statistic (the interpolation's fraction γ).
    n_customers : int
        M.
    quantile : float
        The quantile the ranks belong to.

    Notes
    -----
    numpy's linear quantile of M values is ``(1 − γ) y₍ⱼ₊₁₎ + γ y₍ⱼ₊₂₎`` with ``h = (M − 1) q``,
    ``j = ⌊h⌋``, ``γ = h − j`` (1-based order statistics). Resampling M customers with
    replacement from the mapped values v is drawing ``y_i = F⁻¹(U_i)`` with U_i uniform and
    ``F⁻¹(u) = v₍⌈uM⌉₎``; F⁻¹ is non-decreasing, so ``y₍ₖ₎ = v₍⌈U₍ₖ₎M⌉₎``. The order
    statistic of M uniforms is ``U₍ₖ₎ ~ Beta(k, M − k + 1)`` and, given it, the next one is
    ``U₍ₖ₊₁₎ = U₍ₖ₎ + (1 − U₍ₖ₎) · Beta(1, M − k)`` (the least of the M − k uniforms above).
    The two uniforms are drawn independently of the simulated-customer map, as the customer
    indices of a `BootstrapPlan` are.
    """

    simulated: npt.NDArray[np.int64]
    ranks: npt.NDArray[np.int64]
    weight: float
    n_customers: int
    quantile: float

    @property
    def replicates(self) -> int:
        """Number of replicates B."""
        return int(self.simulated.shape[0])

    @classmethod
    def draw(
        cls,
        n_simulated: int,
        n_customers: int,
        quantile: float,
        replicates: int,
        rng: np.random.Generator,
    ) -> OrderStatisticPlan:
        """Draw a plan: the simulated-customer map first, then the two uniforms per replicate.

        The map takes the same draws from ``rng`` as `BootstrapPlan.draw`'s ``simulated``.
        """
        simulated = rng.integers(0, n_simulated, size=(replicates, n_simulated))
        h = (n_customers - 1) * quantile
        j = int(np.floor(h))
        k = j + 1  # rank of the first order statistic read, 1-based
        first = rng.beta(k, n_customers - k + 1, size=replicates)
        if n_customers - k >= 1:
            gap = rng.beta(1, n_customers - k, size=replicates)
        else:  # M = 1: the second statistic is the first
            gap = np.zeros(replicates)
        second = first + (1.0 - first) * gap
        levels = np.stack([first, second], axis=1)
        ranks = np.clip(np.ceil(levels * n_customers), 1, n_customers).astype(np.int64)
        return cls(simulated, ranks, float(h - j), n_customers, float(quantile))


def campaign_bootstrap_plan(
    seed: int, n_simulated: int, n_customers: int, replicates: int, quantile: float
) -> StreamedBootstrapPlan | OrderStatisticPlan:
    """Return the design-quantile bootstrap plan of a campaign with this seed and these sizes.

    Up to `EXACT_BOOTSTRAP_DRAWS` replicates × customers: `streamed_bootstrap_plan`, the
    customer-by-customer resampling. Above: an `OrderStatisticPlan` from the same stream, whose
    simulated-customer map is that plan's (the first B × N draws of the stream). Either way two
    campaigns with the same seed and sizes get the same plan, hence a paired bootstrap.
    """
    if replicates * n_customers <= EXACT_BOOTSTRAP_DRAWS:
        return streamed_bootstrap_plan(seed, n_simulated, n_customers, replicates)
    rng = stream_generator(seed, BOOTSTRAP_STREAM, n_simulated, n_customers)
    return OrderStatisticPlan.draw(n_simulated, n_customers, quantile, replicates, rng)


@dataclass(frozen=True)
class BootstrapWork:
    """What a campaign's design-quantile bootstrap costs, in customer evaluations.

    Attributes
    ----------
    evaluations : int
        Damage values the bootstrap reads or counts: B × M customer by customer; N × M (every
        customer on every simulated customer's roads) plus B × N × bins (each replicate sums N
        histograms) with the customers' stage as ranks.
    description : str
        The product behind `evaluations`, in words, for an error message.
    exact : bool
        Whether the customers are resampled one by one (`campaign_bootstrap_plan`).
    """

    evaluations: int
    description: str
    exact: bool


def bootstrap_work(n_simulated: int, n_customers: int, replicates: int) -> BootstrapWork:
    """Return the work of the bootstrap `campaign_bootstrap_plan` would plan for these sizes.

    The cost of a comparison's bootstrap too (it uses the same plan), which a service can hold
    to a limit before it accepts a campaign.
    """
    if replicates * n_customers <= EXACT_BOOTSTRAP_DRAWS:
        return BootstrapWork(
            replicates * n_customers,
            f"{replicates} replicates × {n_customers} virtual customers",
            exact=True,
        )
    bins = _histogram_bins(n_simulated)
    return BootstrapWork(
        n_simulated * (n_customers + replicates * bins),
        f"{n_simulated} simulated customers × ({n_customers} virtual customers + "
        f"{replicates} replicates × {bins} histogram bins)",
        exact=False,
    )


def _histogram_bins(n_simulated: int) -> int:
    low, high = HISTOGRAM_BINS
    return int(np.clip(HISTOGRAM_CELLS // max(1, n_simulated * n_simulated), low, high))


@njit
def _count_bins(
    usage: npt.NDArray[np.float64],
    simulations: npt.NDArray[np.float64],
    scale: float,
    simulation_index: npt.NDArray[np.int64],
    lo: float,
    inv: float,
    logarithmic: bool,
    targets: tuple[int, int],
    hist: npt.NDArray[np.int32],
) -> None:
    # One pass, no (M, N) temporaries: each G[c, s'] of the targets s' in [t0, t1) is made,
    # binned and dropped. Threads given disjoint target ranges write disjoint counts.
    k = usage.shape[1]
    t0, t1 = targets
    top = hist.shape[2] - 1
    g = np.empty(t1 - t0)
    for c in range(usage.shape[0]):
        s = simulation_index[c]
        # Accumulated over j for all targets at once: independent sums the compiler can run
        # side by side (a dot product per target would wait on each addition in turn).
        g[:] = 0.0
        for j in range(k):
            p = usage[c, j]
            for t in range(t0, t1):
                g[t - t0] += p * simulations[j, t]
        for t in range(t0, t1):
            x = g[t - t0] * scale
            if logarithmic:
                x = (np.log(x) - lo) * inv + 1.0 if x > 0.0 else 0.0
            else:
                x = (x - lo) * inv + 1.0
            # Below the window to cell 0, above it to the top cell: a clip, no branch (NaN
            # cannot occur, damages being finite).
            b = int(min(max(x, 0.0), top))
            hist[s, t, b] += 1


def _mapped_histograms(
    simulations: npt.NDArray[np.float64],
    simulation_index: npt.NDArray[np.int64],
    usage: npt.NDArray[np.float64],
    scale: float,
    window: tuple[float, float],
    bins: int,
    logarithmic: bool,
) -> npt.NDArray[np.int32]:
    """Count, per group s (customers with s_c = s) and target s', the values G[c, s'] per bin.

    Returns ``hist`` of shape (N, N, bins + 2): ``hist[s, s', 0]`` counts the values below the
    window, ``hist[s, s', bins + 1]`` those at or above its top, the others the window's equal
    bins (equal in log G when ``logarithmic``). Integer counts: no rounding, and the same
    whatever the number of threads (`POPULATION_THREADS`), which split the targets.
    """
    n = simulations.shape[0]
    lo, hi = window
    index = np.ascontiguousarray(simulation_index, dtype=np.int64)
    # int32 counts (M < 2³¹ customers): half the memory the scattered additions walk through.
    hist = np.zeros((n, n, bins + 2), dtype=np.int32)
    args = (
        np.ascontiguousarray(usage, dtype=np.float64),
        np.ascontiguousarray(simulations.T, dtype=np.float64),  # (15, N): targets contiguous
        float(scale),
        index,
        float(lo),
        float(bins / (hi - lo)),
        bool(logarithmic),
    )
    threads = max(1, min(POPULATION_THREADS, n, index.size // 10_000))
    edges = np.linspace(0, n, threads + 1).astype(int)
    ranges = [(int(a), int(b)) for a, b in itertools.pairwise(edges)]
    if threads == 1:
        _count_bins(*args, ranges[0], hist)
    else:
        # The kernel releases the GIL: the threads run side by side.
        with ThreadPoolExecutor(threads) as pool:
            for done in [pool.submit(_count_bins, *args, r, hist) for r in ranges]:
                done.result()
    return hist


@njit
def _count_bins_many(
    usage: npt.NDArray[np.float64],
    simulations: npt.NDArray[np.float64],
    scale: float,
    groups: npt.NDArray[np.int32],
    sizes: npt.NDArray[np.int64],
    los: npt.NDArray[np.float64],
    invs: npt.NDArray[np.float64],
    cells: npt.NDArray[np.int64],
    offsets: npt.NDArray[np.int64],
    targets: tuple[int, int],
    hist: npt.NDArray[np.int32],
) -> None:
    # `_count_bins` for several populations at once: population p uses the first sizes[p]
    # simulated customers, groups[:, p] and its own linear window; G[c, s'] is made once for
    # all of them. Its counts are hist[offsets[p]:] as (sizes[p], sizes[p], cells[p]).
    k = usage.shape[1]
    t0, t1 = targets
    g = np.empty(t1 - t0)
    for c in range(usage.shape[0]):
        g[:] = 0.0
        for j in range(k):
            u = usage[c, j]
            for t in range(t0, t1):
                g[t - t0] += u * simulations[j, t]
        for p in range(sizes.size):
            n = sizes[p]
            width = cells[p]
            top = width - 1
            lo, inv = los[p], invs[p]
            base = offsets[p] + groups[c, p] * n * width
            for t in range(t0, min(t1, n)):
                x = (g[t - t0] * scale - lo) * inv + 1.0
                b = int(min(max(x, 0.0), top))
                hist[base + t * width + b] += 1


def _grouped_histograms(
    simulations: npt.NDArray[np.float64],
    groups: npt.NDArray[np.int32],
    usage: npt.NDArray[np.float64],
    scale: float,
    windows: Sequence[tuple[int, float, float, int]],
) -> list[npt.NDArray[np.int32]]:
    """`_mapped_histograms` (linear) of several populations in one pass over the customers.

    ``windows[p] = (n, lo, hi, bins)``: population p is the first n simulated customers with
    the groups ``groups[:, p]``. Returns one (n, n, bins + 2) count array per population.
    """
    sizes = np.array([w[0] for w in windows], dtype=np.int64)
    cells = np.array([w[3] + 2 for w in windows], dtype=np.int64)
    los = np.array([w[1] for w in windows], dtype=np.float64)
    invs = np.array([w[3] / (w[2] - w[1]) for w in windows], dtype=np.float64)
    lengths = sizes * sizes * cells
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    hist = np.zeros(int(lengths.sum()), dtype=np.int32)
    n_max = int(sizes.max())
    args = (
        np.ascontiguousarray(usage, dtype=np.float64),
        np.ascontiguousarray(simulations[:n_max].T, dtype=np.float64),  # (15, N)
        float(scale),
        np.ascontiguousarray(groups, dtype=np.int32),
        sizes,
        los,
        invs,
        cells,
        offsets,
    )
    threads = max(1, min(POPULATION_THREADS, n_max, groups.shape[0] // 10_000))
    # Thread ranges of targets with equal work: target t serves every population with n > t.
    work = np.cumsum([int((sizes > t).sum()) for t in range(n_max)])
    cuts = np.searchsorted(work, work[-1] * np.arange(1, threads) / threads, side="right")
    edges = [0, *sorted({int(c) for c in cuts if 0 < c < n_max}), n_max]
    ranges = list(itertools.pairwise(edges))
    if len(ranges) == 1:
        _count_bins_many(*args, ranges[0], hist)
    else:
        # The kernel releases the GIL; threads write disjoint targets' counts.
        with ThreadPoolExecutor(len(ranges)) as pool:
            for done in [pool.submit(_count_bins_many, *args, r, hist) for r in ranges]:
                done.result()
    return [
        hist[o : o + ln].reshape(int(n), int(n), int(c))
        for o, ln, n, c in zip(offsets, lengths, sizes, cells, strict=True)
    ]


def _order_statistics(
    hist: npt.NDArray[np.int32] | npt.NDArray[np.int64],
    simulated: npt.NDArray[np.int64],
    ranks: npt.NDArray[np.int64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """Locate the ranked values of every replicate's mapped population in the histograms.

    Returns the position of each value in bin units from the window's bottom (linear within its
    bin: the bin's values are taken evenly spread), shape (B, r), and the bin index per value
    (0: below the window, bins + 1: above it — not located).
    """
    n, _, cells = hist.shape
    b, r = ranks.shape
    where = np.empty((b, r))
    which = np.empty((b, r), dtype=np.int64)
    groups = np.arange(n)[None, :]
    # Replicates whose N histograms are summed at once: (block, N, cells) counts, 4–8 MB.
    block = max(1, (1 << 20) // (n * cells))
    for start in range(0, b, block):
        part = slice(start, start + block)
        # Replicate b's mapped population is the union over s of group s's values on
        # simulated[b, s]: its histogram is the sum of those N histograms.
        cum = hist[groups, simulated[part]].sum(axis=1, dtype=np.int64).cumsum(axis=1)
        rows = np.arange(cum.shape[0])
        for i in range(r):
            k = ranks[part, i]
            idx = (cum < k[:, None]).sum(axis=1)
            idx = np.minimum(idx, cells - 1)
            before = np.where(idx > 0, cum[rows, np.maximum(idx - 1, 0)], 0)
            count = cum[rows, idx] - before
            frac = (k - before - 0.5) / np.maximum(count, 1)
            where[part, i] = (idx - 1) + frac
            which[part, i] = idx
    return where, which


def _locate_window(
    simulations: npt.NDArray[np.float64],
    simulation_index: npt.NDArray[np.int64],
    usage: npt.NDArray[np.float64],
    scale: float,
    plan: OrderStatisticPlan,
) -> tuple[float, float]:
    """Return a window of G values that very likely holds every replicate's ranked values.

    From the first `LOCATOR_CUSTOMERS` customers (a random subsample: customers are drawn
    independently), binned logarithmically: the ranks are scaled to the subsample and widened
    by `LOCATOR_MARGIN_SD` binomial standard deviations, the subsample's own sampling error.
    `grouped_bootstrap_quantile` widens the window if a value still falls outside.
    """
    m_sub = min(plan.n_customers, LOCATOR_CUSTOMERS)
    sub_index = simulation_index[:m_sub]
    g = scale * (usage[:m_sub] @ simulations.T)
    positive = g[g > 0]
    if positive.size == 0:
        return 0.0, float(g.max())
    lo, hi = float(np.log(positive.min())), float(np.log(positive.max()))
    hi += max(1e-9, 1e-9 * abs(hi))
    hist = _mapped_histograms(
        simulations, sub_index, usage[:m_sub], scale, (lo, hi), LOCATOR_BINS, logarithmic=True
    )
    level = plan.ranks / plan.n_customers
    spread = LOCATOR_MARGIN_SD * np.sqrt(m_sub * level * (1.0 - level)) + 1.0
    low_rank = np.clip(np.floor(level[:, 0] * m_sub - spread[:, 0]), 1, m_sub).astype(np.int64)
    high_rank = np.clip(np.ceil(level[:, 1] * m_sub + spread[:, 1]), 1, m_sub).astype(np.int64)
    _, which = _order_statistics(hist, plan.simulated, np.stack([low_rank, high_rank], axis=1))
    width = (hi - lo) / LOCATOR_BINS
    # The outer edges of the bins holding the widened ranks; below the window means G = 0.
    low_bin, high_bin = int(which[:, 0].min()), int(which[:, 1].max())
    low = 0.0 if low_bin == 0 else float(np.exp(lo + (low_bin - 1) * width))
    high = float(np.exp(lo + min(high_bin, LOCATOR_BINS) * width))
    return low, high


def grouped_bootstrap_quantile(
    simulations: npt.NDArray[np.float64],
    simulation_index: npt.NDArray[np.int64],
    usage: npt.NDArray[np.float64],
    scale: float,
    plan: OrderStatisticPlan,
) -> npt.NDArray[np.float64]:
    """Return the population damage quantile of every replicate of an `OrderStatisticPlan`.

    Notes
    -----
    Customers fall into N groups by their simulated customer s_c; replicate b's mapped
    population is the union over s of group s's values ``G[c, σ_b(s)]``, with
    ``G = scale · usage @ simulationsᵀ``. One pass over the customers counts each group's
    values on each target s' in a histogram over a window holding the replicates' ranked values
    (`_locate_window`); a replicate then sums N histograms and reads its two ranked values
    there. Memory is N² × bins counts, time one pass over M plus B × N × bins, whatever M.
    Within a bin the values are taken evenly spread: the error is below one bin, 1/1024 of
    the window for N ≤ 64. A replicate whose value falls outside the window widens it and the
    customers are counted again.
    """
    if simulation_index.shape[0] != plan.n_customers:
        raise ValueError(
            f"the plan is for {plan.n_customers} customers, the population has "
            f"{simulation_index.shape[0]}"
        )
    groups = simulation_index.astype(np.int32)[:, None]
    return _grouped_replicates(simulations, groups, usage, scale, [plan])[0]


def grouped_bootstrap_quantiles(
    simulations: npt.NDArray[np.float64],
    draws: PopulationDraws,
    scale: float,
    plans: Sequence[OrderStatisticPlan],
) -> list[npt.NDArray[np.float64]]:
    """`grouped_bootstrap_quantile` of several populations of the same virtual customers.

    Plan p's population uses the first ``plans[p].simulated.shape[1]`` simulated customers
    (the convergence curve's populations); all are counted in one pass over the customers.
    Each result is the one `grouped_bootstrap_quantile` gives for that population alone.
    """
    m = draws.usage.shape[0]
    groups = np.empty((m, len(plans)), dtype=np.int32)
    for p, plan in enumerate(plans):
        if plan.n_customers != m:
            raise ValueError(f"plan {p} is for {plan.n_customers} customers, not {m}")
        groups[:, p] = draws.simulation_index(plan.simulated.shape[1])
    return _grouped_replicates(simulations, groups, draws.usage, scale, plans)


def _grouped_replicates(
    simulations: npt.NDArray[np.float64],
    groups: npt.NDArray[np.int32],
    usage: npt.NDArray[np.float64],
    scale: float,
    plans: Sequence[OrderStatisticPlan],
) -> list[npt.NDArray[np.float64]]:
    out: list[npt.NDArray[np.float64]] = [np.empty(0)] * len(plans)
    # Per population still to count: [p, n, lo, hi, bins, outer_lo, outer_hi].
    pending: list[list[Any]] = []
    for p, plan in enumerate(plans):
        n = plan.simulated.shape[1]
        sims = simulations[:n]
        # G is a convex combination of a simulated customer's damages (usage rows sum to 1).
        outer_lo, outer_hi = scale * float(sims.min()), scale * float(sims.max())
        pad = 1e-9 * max(abs(outer_hi), outer_hi - outer_lo, np.finfo(float).tiny)
        outer_lo, outer_hi = outer_lo - pad, outer_hi + pad
        if outer_hi - outer_lo <= 4 * pad:  # one damage for all: no sampling variability
            out[p] = np.full(plan.replicates, scale * float(sims.max()))
            continue
        index = groups[:LOCATOR_CUSTOMERS, p].astype(np.int64)
        lo, hi = _locate_window(sims, index, usage, scale, plan)
        lo, hi = max(lo, outer_lo), min(hi, outer_hi)
        if hi <= lo:
            lo, hi = outer_lo, outer_hi
        pending.append([p, n, lo, hi, _histogram_bins(n), outer_lo, outer_hi])
    while pending:
        columns = [row[0] for row in pending]
        hists = _grouped_histograms(
            simulations,
            groups if columns == list(range(len(plans))) else groups[:, columns],
            usage,
            scale,
            [(row[1], row[2], row[3], row[4]) for row in pending],
        )
        again = []
        for row, hist in zip(pending, hists, strict=True):
            p, _, lo, hi, bins, outer_lo, outer_hi = row
            plan = plans[p]
            where, which = _order_statistics(hist, plan.simulated, plan.ranks)
            below, above = bool((which == 0).any()), bool((which == bins + 1).any())
            if below or above:
                # A replicate's value outside the window: widen it on that side (at most to
                # the bounds of G, where nothing is outside) and count again.
                width = hi - lo
                if below:
                    row[2] = max(outer_lo, lo - 3.0 * width)
                if above:
                    row[3] = min(outer_hi, hi + 3.0 * width)
                again.append(row)
                continue
            values = lo + where * ((hi - lo) / bins)
            out[p] = (1.0 - plan.weight) * values[:, 0] + plan.weight * values[:, 1]
        pending = again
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
    progress: Callable[[int], None] | None = None,
) -> list[dict[str, float]]:
    """Return the design quantile and its interval against the number of simulated customers.

    The population with n simulated customers uses the first n of them and the same
    virtual-customer draws, so the curve shows how the estimate settles as N grows. Each point's
    bootstrap is drawn from ``rng`` in turn: a `BootstrapPlan` while points × replicates × M is
    at most `EXACT_BOOTSTRAP_DRAWS`, an `OrderStatisticPlan` above (no replicate × customer
    arrays).
    ``progress`` is called with 1 after each point.
    """
    n_total, m = simulations.shape[0], draws.usage.shape[0]
    sizes = convergence_sizes(n_total)
    ranked: list[npt.NDArray[np.float64]] = []
    # The budget counts the whole curve's resampled customers (all points together).
    if len(sizes) * replicates * m > EXACT_BOOTSTRAP_DRAWS:
        # Every point's plan first (B × n indices and 2B ranks each, drawn in the same order
        # as below), then all points in one pass over the customers.
        plans = [OrderStatisticPlan.draw(n, m, quantile, replicates, rng) for n in sizes]
        ranked = grouped_bootstrap_quantiles(simulations, draws, scale, plans)
    rows = []
    for i, n in enumerate(sizes):
        sub = simulations[:n]
        index = draws.simulation_index(n)
        estimate = float(np.quantile(customer_damage(sub, index, draws.usage, scale), quantile))
        if ranked:
            reps = ranked[i]
        else:  # customer by customer: one plan alive at a time (B × M indices)
            plan = BootstrapPlan.draw(n, m, replicates, rng)
            reps = bootstrap_quantile(sub, index, draws.usage, scale, quantile, plan)
        iv = percentile_interval(estimate, reps, confidence_level)
        rows.append({"n": float(n), "estimate": iv.estimate, "low": iv.low, "high": iv.high})
        if progress is not None:
            progress(1)
    return rows


def damage_contributions(
    simulations: npt.NDArray[np.float64],
    simulation_index: npt.NDArray[np.int64],
    usage: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """Return each situation's share of the population's total damage (sums to 1), shape (15,)."""
    n, k = simulations.shape
    # Σ_c p_cj d[s_c, j] = Σ_s d[s, j] Σ_{c: s_c = s} p_cj: N × 15 group sums, no M × 15 gather.
    groups = np.stack(
        [np.bincount(simulation_index, weights=usage[:, j], minlength=n) for j in range(k)],
        axis=1,
    )
    per: npt.NDArray[np.float64] = (groups * simulations).sum(axis=0)
    total = per.sum()
    return per / total if total > 0 else per
