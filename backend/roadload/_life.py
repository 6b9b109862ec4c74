"""Fatigue life of populations against a design target, and comparisons (METHOD.md §8).

The design target is ``R_t = D_ref(q*)``, the damage at the design quantile q* of a reference
population. The mean fatigue life of the customers at damage quantile q of a population is
``M_fl(q) = R_t / D(q) · mileage``: the 1 % most severe customers (q = 0.99) have the shortest life.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from roadload._population import (
    TABLE_QUANTILES,
    Interval,
    bootstrap_quantile,
    campaign_bootstrap_plan,
    quantile_key,
)
from roadload._result import CampaignResult


class ComparisonError(ValueError):
    """Populations that cannot be compared (different mileage, β or criteria)."""


def mean_fatigue_life(
    damages: npt.ArrayLike,
    target: float,
    mileage_km: float,
    quantiles: Sequence[float] = TABLE_QUANTILES,
) -> dict[str, float]:
    """Return M_fl(q) = target / D(q) · mileage for each quantile q, km."""
    d = np.quantile(np.asarray(damages, dtype=np.float64), list(quantiles))
    return {
        quantile_key(q): float(target / v * mileage_km) for q, v in zip(quantiles, d, strict=True)
    }


@dataclass(frozen=True)
class LifeTable:
    """One population's damages and lives at the table quantiles.

    Attributes
    ----------
    name : str
        Label of the population (file name, campaign id).
    region : str
        Its region.
    damage : dict of str to float
        Damage quantiles by quantile key.
    life_km : dict of str to float
        Mean fatigue life M_fl(q) by quantile key, km.
    design_ratio : Interval
        D(q*) / R_t with its bootstrap interval (>1: more severe than the reference).
    design_life_km : Interval
        M_fl(q*) with its bootstrap interval, km.
    paired : bool
        Whether the interval is a paired bootstrap (same seed, random streams and sizes as the
        reference: common random numbers).
    """

    name: str
    region: str
    damage: dict[str, float]
    life_km: dict[str, float]
    design_ratio: Interval
    design_life_km: Interval
    paired: bool

    def to_dict(self) -> dict[str, Any]:
        """Return the table as a JSON-ready mapping."""
        return {
            "name": self.name,
            "region": self.region,
            "damage": self.damage,
            "life_km": self.life_km,
            "design_ratio": self.design_ratio.to_dict(),
            "design_life_km": self.design_life_km.to_dict(),
            "paired": self.paired,
        }


@dataclass(frozen=True)
class Comparison:
    """Life tables of several populations against one reference.

    Attributes
    ----------
    criterion : str
        The pseudo-damage criterion compared.
    design_quantile : float
        q* of the reference that sets the target.
    mileage_km : float
        Common target mileage, km.
    target : float
        R_t = D_ref(q*).
    reference : str
        Name of the reference population.
    tables : list of LifeTable
        One per population, in the order given.
    """

    criterion: str
    design_quantile: float
    mileage_km: float
    target: float
    reference: str
    tables: list[LifeTable]

    def to_dict(self) -> dict[str, Any]:
        """Return the comparison as a JSON-ready mapping."""
        return {
            "criterion": self.criterion,
            "design_quantile": self.design_quantile,
            "mileage_km": self.mileage_km,
            "target_damage": self.target,
            "reference": self.reference,
            "quantiles": [quantile_key(q) for q in TABLE_QUANTILES],
            "tables": [t.to_dict() for t in self.tables],
        }


def check_comparable(results: Mapping[str, CampaignResult], criterion: str) -> None:
    """Refuse populations with different mileage, β or criteria.

    Raises
    ------
    ComparisonError
        Naming the first mismatch.
    """
    items = list(results.items())
    first_name, first = items[0]
    for name, r in items:
        if criterion not in r.settings.criteria:
            raise ComparisonError(f"{name} has no criterion {criterion!r}")
        for setting in ("mileage_km", "basquin_beta", "criteria"):
            a, b = getattr(first.settings, setting), getattr(r.settings, setting)
            if a != b:
                raise ComparisonError(
                    f"cannot compare {name} with {first_name}: {setting} differs ({b} vs {a})"
                )


def compare(
    results: Mapping[str, CampaignResult],
    reference: str,
    *,
    criterion: str = "sprung_acceleration",
    design_quantile: float | None = None,
    replicates: int | None = None,
    confidence_level: float | None = None,
) -> Comparison:
    """Compare populations against a reference one.

    Parameters
    ----------
    results : mapping of str to CampaignResult
        Populations by name; must contain ``reference``.
    reference : str
        Name of the reference population (the paper: region A).
    criterion : str
        Criterion to compare.
    design_quantile : float, optional
        q*; defaults to the reference's setting.
    replicates, confidence_level : optional
        Bootstrap size and level; default to the reference's settings.

    Returns
    -------
    Comparison

    Notes
    -----
    The interval of D(q*) / R_t resamples both populations. Populations run with the same seed
    and sizes share their random streams and their bootstrap plan: the resampling is then paired,
    which is what makes a vehicle variant's small change resolvable (common random numbers).
    """
    if reference not in results:
        raise ComparisonError(f"the reference {reference!r} is not among the compared results")
    check_comparable(results, criterion)
    ref = results[reference]
    q = ref.settings.design_quantile if design_quantile is None else design_quantile
    if not 0 < q < 1:
        raise ComparisonError(f"design quantile must be strictly between 0 and 1, got {q}")
    b = replicates or ref.settings.bootstrap_replicates
    level = confidence_level or ref.settings.confidence_level
    mileage = ref.settings.mileage_km

    def replicate_quantiles(r: CampaignResult) -> npt.NDArray[np.float64]:
        n, m = r.settings.simulations_per_situation, r.population.usage.shape[0]
        # The campaign's own plan (same seed and sizes: the same plan, hence paired): customer
        # by customer for small populations, the customers' stage as ranks for large ones.
        plan = campaign_bootstrap_plan(r.seed, n, m, b, q)
        return bootstrap_quantile(
            r.simulations.damage[criterion],
            r.customer_simulation,
            r.population.usage,
            r.scale,
            q,
            plan,
        )

    target = float(np.quantile(ref.customers[criterion], q))
    ref_reps = replicate_quantiles(ref)
    alpha = 1.0 - level
    tables = []
    for name, r in results.items():
        damages = r.customers[criterion]
        d_q = float(np.quantile(damages, q))
        reps = ref_reps if r is ref else replicate_quantiles(r)
        ratio_reps = reps / ref_reps
        lo, hi = np.quantile(ratio_reps, [alpha / 2, 1 - alpha / 2])
        ratio = Interval(d_q / target, float(lo), float(hi), level)
        life = Interval(mileage / ratio.estimate, mileage / ratio.high, mileage / ratio.low, level)
        # Common random numbers need the same streams too: a schema-1 result (streams 1) and
        # a schema-2 one of the same seed drove different roads, so their resampling shares
        # indices but no randomness.
        paired = (
            r.seed == ref.seed
            and r.random_streams == ref.random_streams
            and r.settings.simulations_per_situation == ref.settings.simulations_per_situation
            and r.population.usage.shape == ref.population.usage.shape
        )
        tables.append(
            LifeTable(
                name=name,
                region=r.region,
                damage={
                    k: float(v)
                    for k, v in zip(
                        [quantile_key(x) for x in TABLE_QUANTILES],
                        np.quantile(damages, list(TABLE_QUANTILES)),
                        strict=True,
                    )
                },
                life_km=mean_fatigue_life(damages, target, mileage),
                design_ratio=ratio,
                design_life_km=life,
                paired=paired,
            )
        )
    return Comparison(
        criterion=criterion,
        design_quantile=q,
        mileage_km=mileage,
        target=target,
        reference=reference,
        tables=tables,
    )
