"""Synthetic campaign results of any size, for the service's large-result tests and benchmark.

A real M = 10⁶ campaign takes minutes; the service's read side only needs a result of that
shape. `synthetic_result` builds one in a second or two from a seeded generator: lognormal
pseudo-damage per simulated profile, uniform assignments, Dirichlet usage, and the customers'
damage mixed from them as the method does (scale × Σ_j usage_j · d(s_c, j)), with quantiles,
interval, convergence and contributions computed from those customers.
"""

from __future__ import annotations

import numpy as np

import roadload

SITUATIONS = roadload.N_SITUATIONS


def synthetic_result(m: int, *, seed: int, n: int = 20) -> roadload.CampaignResult:
    """Return a `roadload.CampaignResult` of ``m`` virtual customers and ``n`` simulated ones.

    Parameters
    ----------
    m : int
        Virtual customers M (above `roadload.INLINE_CUSTOMERS_MAX`, ``save`` writes a sidecar).
    seed : int
        Seed of every draw (numpy's default generator), and the result's campaign seed.
    n : int
        Simulated customers N.
    """
    rng = np.random.default_rng(seed)
    config = roadload.CampaignSettings(
        simulations_per_situation=n, profile_length_km=0.4, virtual_customers=m
    )
    shape = (n, SITUATIONS)
    damage = {c: rng.lognormal(-20.0, 1.0, size=shape) for c in config.criteria}
    block = roadload.SimulationBlock(
        indices=np.arange(n, dtype=np.int64),
        damage=damage,
        s0=rng.uniform(1e-6, 3e-5, size=shape),  # m³, the range of the reference regions
        theta=rng.uniform(0.2, 3.0, size=shape),
        speed_kmh=rng.uniform(20.0, 130.0, size=shape),
    )
    population = roadload.PopulationDraws(
        assignment=rng.random(m), usage=rng.dirichlet(np.ones(SITUATIONS), size=m)
    )
    s_c = population.simulation_index(n)
    scale = config.mileage_km / config.profile_length_km
    customers = {
        c: scale * np.einsum("mj,mj->m", population.usage, d[s_c]) for c, d in damage.items()
    }
    q = config.design_quantile
    intervals = {}
    convergence = {}
    for c, d in customers.items():
        est, low, high = np.quantile(d, [q, q - 0.002, q + 0.002])
        intervals[c] = roadload.Interval(float(est), float(low), float(high), 0.95)
        convergence[c] = [
            {"n": float(n), "estimate": float(est), "low": float(low), "high": float(high)}
        ]
    contributions = {}
    for c, d in damage.items():
        share = (population.usage * d[s_c]).sum(axis=0)
        contributions[c] = share / share.sum()
    return roadload.CampaignResult(
        region="A",
        seed=seed,
        settings=config,
        vehicle=roadload.DEFAULT_VEHICLE,
        vehicle_overrides={},
        dataset=roadload.reference_region("A"),
        simulations=block,
        population=population,
        customers=customers,
        quantiles={c: roadload.quantile_table(d) for c, d in customers.items()},
        design_quantile_interval=intervals,
        convergence=convergence,
        contributions=contributions,
        provenance={"synthetic": True, "generator_seed": seed},
    )
