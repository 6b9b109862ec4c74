"""A campaign's result: simulations, population, quantiles, intervals — and its result.json."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from roadload._campaign import ProgressCallback, SimulationBlock, run_simulations
from roadload._datasets import RegionDataset
from roadload._population import (
    CONVERGENCE_STREAM,
    Interval,
    PopulationDraws,
    bootstrap_quantile,
    convergence_curve,
    customer_damage,
    damage_contributions,
    draw_population,
    percentile_interval,
    quantile_table,
    stream_generator,
    streamed_bootstrap_plan,
)
from roadload._quarter_car import Vehicle
from roadload._settings import CampaignSettings
from roadload._situations import N_SITUATIONS, SITUATIONS
from roadload._version import __version__

SCHEMA_VERSION = 1

CONVERGENCE_REPLICATES = 200
"""Bootstrap replicates per point of the convergence curve (a curve needs less than a table)."""

USAGE_MODEL_LABELS = {
    "dirichlet": "dirichlet: shares ~ Dirichlet(usage_concentration × mean table); roadload's own "
    "model, the dataset holds only the mean usage table",
    "survey": "survey: each virtual customer takes one individual survey answer",
}


class ResultError(ValueError):
    """A result file is not a roadload campaign result, or is damaged."""


@dataclass(frozen=True)
class CampaignResult:
    """Everything a campaign produced.

    Attributes
    ----------
    region : str
        Region name.
    seed : int
        Campaign seed; the same seed and inputs give the same numbers.
    settings : CampaignSettings
        Settings with the region-dependent defaults resolved.
    vehicle : Vehicle
        Effective vehicle (overrides applied).
    vehicle_overrides : dict
        Overrides as given, e.g. ``{"tyre_stiffness_factor": 1.25}``.
    dataset : RegionDataset
        The inputs the campaign used (a result reports its own inputs).
    simulations : SimulationBlock
        Pseudo-damage per simulated customer and situation, and the draws behind them.
    population : PopulationDraws
        The virtual customers' assignment and usage.
    customers : dict of str to numpy.ndarray, shape (M,)
        Damage of every virtual customer at the target mileage, per criterion.
    quantiles : dict
        Criterion → quantile key → damage.
    design_quantile_interval : dict of str to Interval
        Bootstrap interval of the design-quantile damage, per criterion.
    convergence : dict
        Criterion → rows ``{n, estimate, low, high}``.
    contributions : dict of str to numpy.ndarray, shape (15,)
        Each situation's share of the population damage, per criterion.
    provenance : dict
        Package version, dataset source, timings.
    """

    region: str
    seed: int
    settings: CampaignSettings
    vehicle: Vehicle
    vehicle_overrides: dict[str, Any]
    dataset: RegionDataset
    simulations: SimulationBlock
    population: PopulationDraws
    customers: dict[str, npt.NDArray[np.float64]]
    quantiles: dict[str, dict[str, float]]
    design_quantile_interval: dict[str, Interval]
    convergence: dict[str, list[dict[str, float]]]
    contributions: dict[str, npt.NDArray[np.float64]]
    provenance: dict[str, Any] = field(default_factory=dict)

    @property
    def customer_simulation(self) -> npt.NDArray[np.int64]:
        """s_c of every virtual customer, shape (M,)."""
        return self.population.simulation_index(self.settings.simulations_per_situation)

    @property
    def scale(self) -> float:
        """Return mileage / L: profiles of length L extrapolated to the target mileage."""
        return self.settings.mileage_km / self.settings.profile_length_km

    # -- JSON -------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Return the result.json document."""
        sim = self.simulations
        return {
            "schema_version": SCHEMA_VERSION,
            "kind": "roadload.campaign_result",
            "region": self.region,
            "seed": self.seed,
            "settings": self.settings.to_dict(),
            "vehicle": self.vehicle.to_dict(),
            "vehicle_overrides": dict(self.vehicle_overrides),
            "provenance": dict(self.provenance),
            "dataset": self.dataset.to_dict(),
            "usage_model": USAGE_MODEL_LABELS[self.settings.usage_model or "dirichlet"],
            "situations": [{"road_type": s.road_type, "payload": s.payload} for s in SITUATIONS],
            "simulations": {c: d.tolist() for c, d in sim.damage.items()},
            "draws": {
                "S0": sim.s0.tolist(),
                "theta": sim.theta.tolist(),
                "speed_kmh": sim.speed_kmh.tolist(),
            },
            "customers": {c: d.tolist() for c, d in self.customers.items()},
            "customer_simulation": self.customer_simulation.tolist(),
            "customer_assignment": self.population.assignment.tolist(),
            "customer_usage_percent": (100.0 * self.population.usage).tolist(),
            "quantiles": self.quantiles,
            "design_quantile_interval": {
                c: iv.to_dict() | {"quantile": self.settings.design_quantile}
                for c, iv in self.design_quantile_interval.items()
            },
            "convergence": self.convergence,
            "contributions": {
                c: {s.key: float(v) for s, v in zip(SITUATIONS, share, strict=True)}
                for c, share in self.contributions.items()
            },
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write result.json atomically (a crash never leaves half a file)."""
        target = Path(path)
        tmp = target.with_name(target.name + ".part")
        tmp.write_text(json.dumps(self.to_dict(), allow_nan=False), encoding="utf-8")
        tmp.replace(target)

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> CampaignResult:
        """Rebuild a result from its result.json document.

        Raises
        ------
        ResultError
            When the document is not a campaign result of a known schema version.
        """
        if doc.get("kind") != "roadload.campaign_result":
            raise ResultError("not a roadload campaign result (no kind 'roadload.campaign_result')")
        if doc.get("schema_version") != SCHEMA_VERSION:
            raise ResultError(f"unsupported result schema_version {doc.get('schema_version')!r}")
        try:
            settings = CampaignSettings.from_dict(doc["settings"])
            criteria = settings.criteria
            n = settings.simulations_per_situation

            def arr(value: Any, shape: tuple[int, ...]) -> npt.NDArray[np.float64]:
                a = np.asarray(value, dtype=np.float64)
                if a.shape != shape:
                    raise ResultError(f"array of shape {a.shape}, expected {shape}")
                return a

            draws = doc["draws"]
            block = SimulationBlock(
                indices=np.arange(n, dtype=np.int64),
                damage={c: arr(doc["simulations"][c], (n, N_SITUATIONS)) for c in criteria},
                s0=arr(draws["S0"], (n, N_SITUATIONS)),
                theta=arr(draws["theta"], (n, N_SITUATIONS)),
                speed_kmh=arr(draws["speed_kmh"], (n, N_SITUATIONS)),
            )
            m = int(settings.virtual_customers or 0)
            population = PopulationDraws(
                assignment=arr(doc["customer_assignment"], (m,)),
                usage=arr(doc["customer_usage_percent"], (m, N_SITUATIONS)) / 100.0,
            )
            intervals = {
                c: Interval(
                    float(v["estimate"]),
                    float(v["low"]),
                    float(v["high"]),
                    float(v["confidence_level"]),
                )
                for c, v in doc["design_quantile_interval"].items()
            }
            return cls(
                region=str(doc["region"]),
                seed=int(doc["seed"]),
                settings=settings,
                vehicle=Vehicle.from_dict(doc["vehicle"]),
                vehicle_overrides=dict(doc.get("vehicle_overrides", {})),
                dataset=RegionDataset.from_dict(str(doc["region"]), doc["dataset"]),
                simulations=block,
                population=population,
                customers={c: arr(doc["customers"][c], (m,)) for c in criteria},
                quantiles={
                    c: {k: float(v) for k, v in q.items()} for c, q in doc["quantiles"].items()
                },
                design_quantile_interval=intervals,
                convergence={c: list(rows) for c, rows in doc.get("convergence", {}).items()},
                contributions={
                    c: np.array([float(v[s.key]) for s in SITUATIONS])
                    for c, v in doc.get("contributions", {}).items()
                },
                provenance=dict(doc.get("provenance", {})),
            )
        except ResultError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            what = f"missing field {exc.args[0]!r}" if isinstance(exc, KeyError) else str(exc)
            raise ResultError(f"damaged result document: {what}") from None

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> CampaignResult:
        """Read a result.json file.

        Raises
        ------
        ResultError
            When the file is not valid JSON or not a campaign result.
        """
        try:
            doc = json.loads(Path(path).read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise ResultError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
        except UnicodeDecodeError:
            raise ResultError(f"{path}: not a text file") from None
        if not isinstance(doc, dict):
            raise ResultError(f"{path}: not a roadload campaign result")
        return cls.from_dict(doc)


def build_result(
    dataset: RegionDataset,
    vehicle: Vehicle,
    settings: CampaignSettings,
    seed: int,
    simulations: SimulationBlock,
    *,
    vehicle_overrides: Mapping[str, Any] | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> CampaignResult:
    """Turn the simulations of all N customers into a population and its statistics.

    Parameters
    ----------
    dataset : RegionDataset
        The region the campaign ran on (usage table, survey rows).
    vehicle : Vehicle
        The effective vehicle (overrides already applied).
    settings : CampaignSettings
        Resolved settings (see `CampaignSettings.resolved`).
    seed : int
        Campaign seed (drives the population and bootstrap streams).
    simulations : SimulationBlock
        Customers 0..N−1, e.g. merged from chunks.
    vehicle_overrides, provenance : mapping, optional
        Recorded as given.
    """
    n = settings.simulations_per_situation
    if not np.array_equal(simulations.indices, np.arange(n)):
        raise ValueError(f"simulations must hold customers 0..{n - 1} exactly")
    if settings.virtual_customers is None or settings.usage_model is None:
        raise ValueError("settings must be resolved against the dataset first")
    m = settings.virtual_customers
    draws = draw_population(
        seed,
        m,
        settings.usage_model,
        dataset.usage_vector(),
        concentration=settings.usage_concentration,
        survey_rows=dataset.survey_rows,
    )
    index = draws.simulation_index(n)
    scale = settings.mileage_km / settings.profile_length_km
    q = settings.design_quantile
    # Drawn block by block whenever it is used: the whole plan is B × (N + M) indices.
    plan = streamed_bootstrap_plan(seed, n, m, settings.bootstrap_replicates)
    customers, quantiles, intervals, convergence, contributions = {}, {}, {}, {}, {}
    for criterion, d in simulations.damage.items():
        damage = customer_damage(d, index, draws.usage, scale)
        customers[criterion] = damage
        quantiles[criterion] = quantile_table(damage)
        reps = bootstrap_quantile(d, index, draws.usage, scale, q, plan)
        intervals[criterion] = percentile_interval(
            float(np.quantile(damage, q)), reps, settings.confidence_level
        )
        convergence[criterion] = convergence_curve(
            d,
            draws,
            scale,
            q,
            CONVERGENCE_REPLICATES,
            settings.confidence_level,
            stream_generator(seed, CONVERGENCE_STREAM),
        )
        contributions[criterion] = damage_contributions(d, index, draws.usage)
    prov = {"package": "roadload", "version": __version__, "dataset_source": dataset.source}
    prov.update(provenance or {})
    return CampaignResult(
        region=dataset.name,
        seed=seed,
        settings=settings,
        vehicle=vehicle,
        vehicle_overrides=dict(vehicle_overrides or {}),
        dataset=dataset,
        simulations=simulations,
        population=draws,
        customers=customers,
        quantiles=quantiles,
        design_quantile_interval=intervals,
        convergence=convergence,
        contributions=contributions,
        provenance=prov,
    )


def run_campaign(
    dataset: RegionDataset,
    vehicle: Vehicle,
    settings: CampaignSettings,
    seed: int,
    *,
    vehicle_overrides: Mapping[str, Any] | None = None,
    workers: int = 1,
    progress: ProgressCallback | None = None,
) -> CampaignResult:
    """Run a whole campaign: simulations, population, quantiles and intervals.

    Parameters
    ----------
    dataset : RegionDataset
        Region statistics.
    vehicle : Vehicle
        Base vehicle; ``vehicle_overrides`` are applied to it.
    settings : CampaignSettings
        Settings; region-dependent defaults are resolved here.
    seed : int
        Campaign seed (>= 0).
    vehicle_overrides : mapping, optional
        Parameter values by vehicle.json key and/or ``tyre_stiffness_factor``.
    workers : int
        Processes for the simulations.
    progress : callable, optional
        Called with the number of profiles finished (N × 15 in all).
    """
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be a whole number >= 0, got {seed!r}")
    resolved = settings.resolved(
        surveyed_customers=dataset.surveyed_customers,
        has_survey_rows=dataset.survey_rows is not None,
    )
    effective = vehicle.with_overrides(vehicle_overrides) if vehicle_overrides else vehicle
    t0 = time.perf_counter()
    block = run_simulations(dataset, effective, resolved, seed, workers=workers, progress=progress)
    t1 = time.perf_counter()
    result = build_result(
        dataset, effective, resolved, seed, block, vehicle_overrides=vehicle_overrides
    )
    t2 = time.perf_counter()
    # Timings are facts about this run, not results: they live in provenance only.
    result.provenance["timing_s"] = {
        "simulations": round(t1 - t0, 3),
        "population": round(t2 - t1, 3),
    }
    result.provenance["workers"] = workers
    return result
