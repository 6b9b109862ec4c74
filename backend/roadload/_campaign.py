"""Simulated campaign: N customers × 15 situations × L km of random road (METHOD.md §6).

Every random draw of simulated customer ``s`` comes from ``SeedSequence(seed, spawn_key=(0, s, k))``
(k = 0 for the speed vector, k = 1 + j for situation j), so a customer's numbers depend on the seed
and on ``s`` alone: any split of the customers into chunks, on any number of processes, gives
identical results. The population draws use their own key (see ``roadload._population``).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from roadload._datasets import RegionDataset
from roadload._fused import simulate_damage
from roadload._quarter_car import Vehicle, discretize
from roadload._road import RoadProfile, generate_profile
from roadload._settings import CampaignSettings
from roadload._situations import N_SITUATIONS, SITUATIONS
from roadload._speed import draw_speeds

CUSTOMER_STREAM = 0
"""First spawn-key word of every simulated customer's streams."""

MAX_REDRAWS = 10_000
"""Draws of S0 or θ before a truncation that (almost) never accepts is reported as an error."""

ProgressCallback = Callable[[int], None]
"""Called with the number of situations just finished (1 per simulated profile)."""


class CampaignCancelled(Exception):
    """The caller asked the campaign to stop (checked between situations)."""


class TruncationError(ValueError):
    """A truncated draw (S0 > 0, θ >= theta_min) rejects (almost) every value."""


@dataclass(frozen=True)
class SimulationBlock:
    """Results of a set of simulated customers.

    Attributes
    ----------
    indices : numpy.ndarray of int64, shape (n,)
        Simulated-customer indices s, increasing.
    damage : dict of str to numpy.ndarray, shape (n, 15)
        Pseudo-damage of one profile of length L per criterion and situation, (m/s²)^β for the
        accelerations, m^β for suspension travel.
    s0 : numpy.ndarray, shape (n, 15)
        Drawn S0 behind every profile, m³.
    theta : numpy.ndarray, shape (n, 15)
        Drawn θ behind every profile.
    speed_kmh : numpy.ndarray, shape (n, 15)
        Drawn mean speed behind every profile, km/h.
    """

    indices: npt.NDArray[np.int64]
    damage: dict[str, npt.NDArray[np.float64]]
    s0: npt.NDArray[np.float64]
    theta: npt.NDArray[np.float64]
    speed_kmh: npt.NDArray[np.float64]

    @property
    def size(self) -> int:
        """Number of simulated customers in the block."""
        return int(self.indices.size)

    @staticmethod
    def concatenate(blocks: Iterable[SimulationBlock]) -> SimulationBlock:
        """Merge blocks into one, ordered by customer index.

        Raises
        ------
        ValueError
            When blocks overlap or carry different criteria.
        """
        parts = sorted(blocks, key=lambda b: int(b.indices[0]) if b.size else -1)
        parts = [b for b in parts if b.size]
        if not parts:
            raise ValueError("no simulated customers to concatenate")
        criteria = list(parts[0].damage)
        if any(list(b.damage) != criteria for b in parts):
            raise ValueError("blocks carry different criteria")
        idx = np.concatenate([b.indices for b in parts])
        order = np.argsort(idx, kind="stable")
        if np.any(np.diff(idx[order]) == 0):
            raise ValueError("blocks overlap: a simulated customer appears twice")

        def cat(arrays: Sequence[npt.NDArray[np.float64]]) -> npt.NDArray[np.float64]:
            return np.concatenate(arrays)[order]

        return SimulationBlock(
            indices=idx[order],
            damage={c: cat([b.damage[c] for b in parts]) for c in criteria},
            s0=cat([b.s0 for b in parts]),
            theta=cat([b.theta for b in parts]),
            speed_kmh=cat([b.speed_kmh for b in parts]),
        )


def customer_generator(seed: int, customer: int, stream: int) -> np.random.Generator:
    """Return the generator of one simulated customer's stream.

    Parameters
    ----------
    seed : int
        Campaign seed (>= 0).
    customer : int
        Simulated-customer index s (>= 0).
    stream : int
        0 for the speed vector, 1 + j for situation j.
    """
    ss = np.random.SeedSequence(seed, spawn_key=(CUSTOMER_STREAM, customer, stream))
    return np.random.Generator(np.random.PCG64(ss))


def _truncated_normal(
    mean: float, std: float, accept: Callable[[float], bool], rng: np.random.Generator, what: str
) -> float:
    # Redraw (never clip): clipping would pile probability on the bound, and the tails matter —
    # section damage grows like r³, so the smallest θ dominate the top of the population.
    for _ in range(MAX_REDRAWS):
        value = mean + std * float(rng.standard_normal())
        if accept(value):
            return value
    raise TruncationError(
        f"{what}: no acceptable draw from N({mean:g}, {std:g}²) in {MAX_REDRAWS} tries"
    )


def _situation_road(
    dataset: RegionDataset,
    settings: CampaignSettings,
    seed: int,
    customer: int,
    situation: int,
    *,
    dtype: npt.DTypeLike = np.float64,
) -> tuple[float, float, RoadProfile]:
    # dtype only changes the storage of the heights: float32 holds the very values of the
    # single-precision generator, which float64 (for callers who keep the profile) widens.
    stats = dataset.road_types[SITUATIONS[situation].road_type]
    rng = customer_generator(seed, customer, 1 + situation)
    s0 = _truncated_normal(
        stats.s0_mean,
        stats.s0_std,
        lambda v: v > 0.0,
        rng,
        f"S0 of {SITUATIONS[situation].road_type}",
    )
    theta_min = settings.theta_min
    theta = _truncated_normal(
        stats.theta_mean,
        stats.theta_std,
        lambda v: v >= theta_min,
        rng,
        f"theta of {SITUATIONS[situation].road_type}",
    )
    profile = generate_profile(
        s0,
        theta,
        settings.profile_length_m,
        rng,
        spatial_step_m=settings.spatial_step_m,
        band_per_m=settings.band_per_m,
        section_length_m=settings.section_length_m,
        dtype=dtype,
    )
    return s0, theta, profile


def customer_speeds(
    dataset: RegionDataset, settings: CampaignSettings, seed: int, customer: int
) -> npt.NDArray[np.float64]:
    """Return the 15 mean speeds of simulated customer ``customer``, km/h."""
    stats = dataset.situation_stats()
    return draw_speeds(
        [st.speed_mean_kmh for st in stats],
        [st.speed_std_kmh for st in stats],
        settings.speed_correlation,
        settings.speed_min_kmh,
        customer_generator(seed, customer, 0),
    )


def regenerate_road(
    dataset: RegionDataset, settings: CampaignSettings, seed: int, customer: int, situation: int
) -> tuple[float, float, float, RoadProfile]:
    """Regenerate the road one simulated customer drove in one situation.

    Returns
    -------
    s0 : float
        Drawn S0, m³.
    theta : float
        Drawn θ.
    speed_kmh : float
        Drawn mean speed, km/h.
    profile : RoadProfile
        The very profile the campaign simulated (same seed, same streams).
    """
    if not 0 <= situation < N_SITUATIONS:
        raise ValueError(f"situation must be in 0..{N_SITUATIONS - 1}, got {situation}")
    if customer < 0:
        raise ValueError(f"customer index must be >= 0, got {customer}")
    speed = float(customer_speeds(dataset, settings, seed, customer)[situation])
    s0, theta, profile = _situation_road(dataset, settings, seed, customer, situation)
    return s0, theta, speed, profile


def simulate_customers(
    dataset: RegionDataset,
    vehicle: Vehicle,
    settings: CampaignSettings,
    seed: int,
    indices: Iterable[int],
    *,
    progress: ProgressCallback | None = None,
    should_cancel: Callable[[], bool] | None = None,
) -> SimulationBlock:
    """Simulate the given customers over all 15 situations.

    Only one profile is alive at a time, whatever the campaign size, and the responses are never
    stored: `roadload._fused.simulate_damage` counts them as it simulates.

    Parameters
    ----------
    dataset : RegionDataset
        Road, speed and usage statistics of the region.
    vehicle : Vehicle
        Quarter-car parameters (sprung mass per payload).
    settings : CampaignSettings
        Campaign settings (criteria, L, Δx, band, β, truncations).
    seed : int
        Campaign seed.
    indices : iterable of int
        Simulated-customer indices to run (any subset of 0..N−1, or beyond).
    progress : callable, optional
        Called with 1 after every simulated profile.
    should_cancel : callable, optional
        Polled between situations; when it returns True, `CampaignCancelled` is raised.

    Returns
    -------
    SimulationBlock
    """
    idx = np.array(sorted(set(int(i) for i in indices)), dtype=np.int64)
    if idx.size and idx[0] < 0:
        raise ValueError("simulated-customer indices must be >= 0")
    n = idx.size
    criteria = settings.criteria
    damage = {c: np.empty((n, N_SITUATIONS)) for c in criteria}
    s0 = np.empty((n, N_SITUATIONS))
    theta = np.empty((n, N_SITUATIONS))
    speed = np.empty((n, N_SITUATIONS))
    cars = {p: vehicle.quarter_car(p) for p in {s.payload for s in SITUATIONS}}
    for row, customer in enumerate(idx):
        speed[row] = customer_speeds(dataset, settings, seed, int(customer))
        for j, situation in enumerate(SITUATIONS):
            if should_cancel is not None and should_cancel():
                raise CampaignCancelled(f"cancelled before customer {customer}, situation {j}")
            # float32 heights: the generator's own values, read by the fused kernel without a
            # 3.2 MB float64 copy per 20 km (the damage equals that of the float64 heights).
            s0[row, j], theta[row, j], profile = _situation_road(
                dataset, settings, seed, int(customer), j, dtype=np.float32
            )
            dt = settings.spatial_step_m / (speed[row, j] / 3.6)
            model = discretize(cars[situation.payload], dt, hold="foh")
            # One pass: simulation and rainflow counting of every criterion, no response stored.
            values = simulate_damage(
                model, profile.heights, settings.basquin_beta, outputs=criteria
            )
            for k, criterion in enumerate(criteria):
                damage[criterion][row, j] = values[k]
            del profile
            if progress is not None:
                progress(1)
    return SimulationBlock(indices=idx, damage=damage, s0=s0, theta=theta, speed_kmh=speed)


def split_indices(n: int, chunks: int) -> list[list[int]]:
    """Split customers 0..n−1 into ``chunks`` contiguous groups of near-equal size."""
    chunks = max(1, min(chunks, n))
    bounds = np.linspace(0, n, chunks + 1).round().astype(int)
    return [list(range(a, b)) for a, b in itertools.pairwise(bounds) if b > a]


def limit_math_threads() -> None:
    """Limit BLAS/OpenMP to one thread in this process, for good.

    The parallelism is across processes. A forked pool process inherits a BLAS thread pool
    sized for the whole machine, whose threads spin between the small matrix products of the
    discretisation: measured on 2 cores, two processes each ran at half speed (50 ms instead of
    22 ms per 20 km profile) until BLAS was limited to one thread.
    """
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)


def warm_up_kernels(vehicle: Vehicle, settings: CampaignSettings) -> None:
    """Load the compiled kernels a campaign uses, for the argument types it uses.

    Called before a pool forks, so every pool process inherits machine code instead of each
    loading it from the on-disk cache (about 0.3 s per process).
    """
    model = discretize(vehicle.quarter_car(SITUATIONS[0].payload), 1e-3, hold="foh")
    # float32, as `simulate_customers` feeds it; simulate_damage compiles one variant per dtype.
    simulate_damage(
        model, np.zeros(16, dtype=np.float32), settings.basquin_beta, outputs=settings.criteria
    )


def _run_chunk(
    args: tuple[RegionDataset, Vehicle, CampaignSettings, int, list[int]],
) -> SimulationBlock:
    dataset, vehicle, settings, seed, indices = args
    return simulate_customers(dataset, vehicle, settings, seed, indices)


def run_simulations(
    dataset: RegionDataset,
    vehicle: Vehicle,
    settings: CampaignSettings,
    seed: int,
    *,
    workers: int = 1,
    chunks: int | None = None,
    progress: ProgressCallback | None = None,
) -> SimulationBlock:
    """Run all N simulated customers, in ``workers`` processes.

    Parameters
    ----------
    dataset, vehicle, settings, seed
        As for `simulate_customers`.
    workers : int
        Processes; 1 runs in this process.
    chunks : int, optional
        Number of chunks of customers (default: N, one customer per task, which balances 2–8
        processes well). The result does not depend on it.
    progress : callable, optional
        Called with the number of profiles finished.

    Returns
    -------
    SimulationBlock
        All customers 0..N−1.
    """
    n = settings.simulations_per_situation
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    groups = split_indices(n, chunks if chunks is not None else n)
    if workers == 1:
        from threadpoolctl import threadpool_limits

        # In this process, but only for the duration: the caller's own BLAS setting is restored.
        with threadpool_limits(limits=1):
            blocks = [
                simulate_customers(dataset, vehicle, settings, seed, g, progress=progress)
                for g in groups
            ]
        return SimulationBlock.concatenate(blocks)
    warm_up_kernels(vehicle, settings)
    results: list[SimulationBlock] = []
    with ProcessPoolExecutor(
        max_workers=min(workers, len(groups)), initializer=limit_math_threads
    ) as pool:
        futures = {
            pool.submit(_run_chunk, (dataset, vehicle, settings, seed, g)): len(g) for g in groups
        }
        for fut in as_completed(futures):
            results.append(fut.result())
            if progress is not None:
                progress(futures[fut] * N_SITUATIONS)
    return SimulationBlock.concatenate(results)
