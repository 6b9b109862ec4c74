"""Sensitivity studies: a baseline campaign and one-at-a-time variations of its settings.

A study answers "which unmeasured assumption does the design target hang on, and by how much?".
Every variant is the baseline with one setting changed, run with the baseline's seed. Because
each quantity of a simulated customer's road comes from its own child stream (`roadload._campaign`)
and the population and bootstrap streams depend on the seed and the sizes only, a variant drives
the same customers over the same random numbers: the ratio of its design quantile to the
baseline's is a paired (common-random-numbers) measurement, and its bootstrap interval resamples
both with one plan, so it is far narrower than the two campaigns' own intervals suggest.

Variants whose settings differ from the baseline's only in the population stage (usage, mileage,
design quantile, population size, bootstrap settings: `POPULATION_SETTINGS`) reuse the baseline's
simulations; the others run their own. The document (`study_document`) is what ``study.json``
holds; its layout is in docs/studies.md.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from roadload._campaign import ProgressCallback, SimulationBlock, effective_vehicle, run_simulations
from roadload._datasets import RegionDataset
from roadload._population import (
    TABLE_QUANTILES,
    bootstrap_quantile,
    campaign_bootstrap_plan,
    percentile_interval,
    quantile_key,
)
from roadload._quarter_car import Vehicle
from roadload._result import SCHEMA_VERSION, CampaignResult, build_result
from roadload._settings import CampaignSettings, SettingsError, declared_settings
from roadload._situations import N_SITUATIONS
from roadload._version import __version__

POPULATION_SETTINGS: Final = frozenset(
    {
        "virtual_customers",
        "mileage_km",
        "usage_model",
        "usage_concentration",
        "design_quantile",
        "bootstrap_replicates",
        "confidence_level",
    }
)
"""Settings that change only the population stage: their variants reuse the baseline's
simulations (the simulated customers' roads, speeds and damages do not depend on them)."""

NOT_FACTORS: Final = frozenset({"criteria"})
"""Settings that cannot be a study factor (a variant must measure the baseline's criteria)."""

PRESETS: Final[Mapping[str, tuple[str, ...]]] = {
    "paper_assumptions": (
        "usage_concentration=5,100",
        "s0_distribution=lognormal",
        "theta_min=0.1,0.3",
        "roads_per_situation=8",
        "tyre_envelope_m=0.2",
        "band_per_m=0.01:5",
    ),
    "vehicle_10_percent": (
        "sprung_mass_factor=0.9,1.1",
        "unsprung_mass_factor=0.9,1.1",
        "suspension_stiffness_factor=0.9,1.1",
        "suspension_damping_factor=0.9,1.1",
        "tyre_stiffness_factor=0.9,1.1",
    ),
}
"""Named sets of factors (``--preset NAME``; the dashboard's presets): the assumptions the paper
makes without measuring them, and every vehicle parameter ±10 %."""

STUDY_KIND: Final = "study"
"""``kind`` of a study.json document."""


class StudyError(ValueError):
    """A study's factor, level or reference is invalid (the message names it)."""


# -- factors -----------------------------------------------------------------------------------
def _settable() -> dict[str, Any]:
    return {s.name: s for s in declared_settings() if s.name not in NOT_FACTORS}


@dataclass(frozen=True)
class Factor:
    """One setting varied by a study, and its levels.

    Attributes
    ----------
    name : str
        Canonical name of a `CampaignSettings` field.
    levels : tuple
        The values to try, typed as the setting is: numbers, names (``"lognormal"``) or, for a
        pair setting (``band_per_m``), tuples of two numbers.
    """

    name: str
    levels: tuple[Any, ...]

    @property
    def population_only(self) -> bool:
        """Whether the factor changes only the population stage (see `POPULATION_SETTINGS`)."""
        return self.name in POPULATION_SETTINGS

    def to_dict(self) -> dict[str, Any]:
        """Return ``{"name", "levels"}``, JSON-ready (pairs as lists)."""
        return {"name": self.name, "levels": [_level_json(v) for v in self.levels]}


def _level_json(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _typed_level(name: str, kind: str, value: Any) -> Any:
    """Return ``value`` as the setting ``name`` of ``kind`` takes it (JSON or typed form)."""
    if kind == "float_pair":
        if isinstance(value, list | tuple) and len(value) == 2:
            return tuple(float(v) if _is_number(v) else v for v in value)
        return value
    if kind == "float" and _is_number(value):
        return float(value)
    if kind == "int" and isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _parse_level(name: str, kind: str, text: str) -> Any:
    text = text.strip()
    parts = text.split(":")
    if kind == "float_pair" and len(parts) != 2:
        raise StudyError(
            f"factor {name}: level {text!r} must be two numbers LOW:HIGH (e.g. 0.01:5)"
        )
    try:
        if kind == "float_pair":
            return (float(parts[0]), float(parts[1]))
        if kind == "float":
            return float(text)
        if kind == "int":
            return int(text)
    except ValueError:
        raise StudyError(f"factor {name}: level {text!r} is not a number") from None
    return text


def parse_factor(text: str) -> Factor:
    """Parse ``NAME=L1,L2[,...]`` (the CLI's ``--factor``).

    A level is a number, a name (``s0_distribution=lognormal``) or, for a pair setting, two
    numbers ``LOW:HIGH`` (``band_per_m=0.01:5``). Ranges are checked by `plan_study`.

    Raises
    ------
    StudyError
        For an unknown setting, a setting that cannot vary, or a level of the wrong form.
    """
    name, sep, levels = text.partition("=")
    name = name.strip().replace("-", "_")
    if not sep or not levels.strip():
        raise StudyError(f"factor {text!r} must read NAME=LEVEL[,LEVEL...]")
    kind = _declared_kind(name)
    parsed = tuple(_parse_level(name, kind, part) for part in levels.split(",") if part.strip())
    return factor_from_dict({"name": name, "levels": list(parsed)})


def _declared_kind(name: str) -> str:
    settable = _settable()
    if name not in settable:
        if name in NOT_FACTORS:
            raise StudyError(f"factor {name}: cannot be varied (every variant keeps the criteria)")
        raise StudyError(f"factor {name}: not a campaign setting")
    return str(settable[name].info.kind)


def factor_from_dict(data: Mapping[str, Any]) -> Factor:
    """Build a factor from ``{"name": ..., "levels": [...]}`` (the API's form; a pair as a list).

    Raises
    ------
    StudyError
        For an unknown setting, no levels, or repeated levels.
    """
    name = data.get("name")
    levels = data.get("levels")
    if not isinstance(name, str):
        raise StudyError(f"a factor needs a setting name, got {name!r}")
    kind = _declared_kind(name)
    if not isinstance(levels, list | tuple) or not levels:
        raise StudyError(f"factor {name}: give at least one level")
    typed = tuple(_typed_level(name, kind, v) for v in levels)
    if len(set(map(repr, typed))) != len(typed):
        raise StudyError(f"factor {name}: a level is repeated")
    return Factor(name, typed)


def preset_factors(name: str) -> tuple[Factor, ...]:
    """Return the factors of the preset ``name`` (see `PRESETS`).

    Raises
    ------
    StudyError
        For an unknown preset.
    """
    if name not in PRESETS:
        raise StudyError(f"unknown preset {name!r} (expected {', '.join(PRESETS)})")
    return tuple(parse_factor(text) for text in PRESETS[name])


# -- the plan ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Variant:
    """One campaign of a study.

    Attributes
    ----------
    index : int
        0 for the baseline, then factor by factor and level by level.
    factor : str or None
        The varied setting; None for the baseline.
    level : Any
        Its value (None for the baseline).
    settings : CampaignSettings
        Resolved settings of the variant.
    vehicle : Vehicle
        Effective vehicle (overrides and the settings' vehicle factors applied).
    simulates : bool
        False when the variant reuses the baseline's simulations (its settings differ only in
        the population stage).
    """

    index: int
    factor: str | None
    level: Any
    settings: CampaignSettings
    vehicle: Vehicle
    simulates: bool

    @property
    def level_json(self) -> Any:
        """The level as JSON holds it (a pair as a list)."""
        return _level_json(self.level)

    @property
    def label(self) -> str:
        """``"baseline"`` or ``"name=level"``."""
        if self.factor is None:
            return "baseline"
        level = self.level
        shown = ":".join(f"{v:g}" for v in level) if isinstance(level, tuple) else level
        return f"{self.factor}={shown:g}" if _is_number(shown) else f"{self.factor}={shown}"


def _simulation_part(settings: CampaignSettings) -> dict[str, Any]:
    return {k: v for k, v in settings.to_dict().items() if k not in POPULATION_SETTINGS}


@dataclass(frozen=True)
class StudyPlan:
    """The variants of a study, before anything runs.

    Attributes
    ----------
    region : str
        Region name.
    seed : int
        The seed of every variant.
    factors : tuple of Factor
        As given.
    variants : tuple of Variant
        The baseline first.
    vehicle_overrides : dict
        Applied to the base vehicle of every variant.
    """

    region: str
    seed: int
    factors: tuple[Factor, ...]
    variants: tuple[Variant, ...]
    vehicle_overrides: dict[str, Any] = field(default_factory=dict)

    @property
    def baseline(self) -> Variant:
        """The baseline variant (index 0)."""
        return self.variants[0]

    @property
    def simulating(self) -> tuple[Variant, ...]:
        """The variants that run simulations of their own (the baseline first)."""
        return tuple(v for v in self.variants if v.simulates)

    def profiles(self) -> int:
        """Return the simulated profiles of the whole study: N × 15 per simulating variant."""
        return sum(v.settings.simulations_per_situation * N_SITUATIONS for v in self.simulating)

    def to_dict(self) -> dict[str, Any]:
        """Return the plan, JSON-ready (`from_dict` rebuilds it)."""
        return {
            "region": self.region,
            "seed": self.seed,
            "factors": [f.to_dict() for f in self.factors],
            "vehicle_overrides": dict(self.vehicle_overrides),
            "variants": [
                {
                    "index": v.index,
                    "factor": v.factor,
                    "level": v.level_json,
                    "label": v.label,
                    "simulates": v.simulates,
                    "settings": v.settings.to_dict(),
                }
                for v in self.variants
            ],
        }

    @classmethod
    def from_dict(
        cls, data: Mapping[str, Any], dataset: RegionDataset, vehicle: Vehicle
    ) -> StudyPlan:
        """Rebuild a plan stored by `to_dict` (the base vehicle and dataset given again).

        Raises
        ------
        StudyError
            When the stored variants are not those the factors give (a changed core).
        """
        baseline = CampaignSettings.from_dict(data["variants"][0]["settings"])
        plan = plan_study(
            dataset,
            vehicle,
            baseline,
            int(data["seed"]),
            [factor_from_dict(f) for f in data["factors"]],
            vehicle_overrides=data.get("vehicle_overrides") or None,
        )
        if [v.settings.to_dict() for v in plan.variants] != [
            v["settings"] for v in data["variants"]
        ]:
            raise StudyError("the stored study's variants differ from what its factors give")
        return plan


def plan_study(
    dataset: RegionDataset,
    vehicle: Vehicle,
    settings: CampaignSettings,
    seed: int,
    factors: Sequence[Factor],
    *,
    vehicle_overrides: Mapping[str, Any] | None = None,
) -> StudyPlan:
    """Resolve the baseline and every variant, checking each level as a campaign would.

    Parameters
    ----------
    dataset : RegionDataset
        Region statistics.
    vehicle : Vehicle
        Base vehicle (vehicle.json).
    settings : CampaignSettings
        The baseline's settings (region defaults resolved here).
    seed : int
        Seed of every variant (>= 0).
    factors : sequence of Factor
        Distinct settings, each with its levels.
    vehicle_overrides : mapping, optional
        As for `roadload.run_campaign`, applied to every variant.

    Returns
    -------
    StudyPlan

    Raises
    ------
    StudyError
        For no factors, a repeated factor, or a level the settings refuse (named).
    """
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise StudyError(f"seed must be a whole number >= 0, got {seed!r}")
    if not factors:
        raise StudyError("a study needs at least one factor")
    names = [f.name for f in factors]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise StudyError(f"factor {repeated[0]} is given twice: list all its levels once")
    overrides = dict(vehicle_overrides or {})

    def resolve(s: CampaignSettings) -> CampaignSettings:
        return s.resolved(
            surveyed_customers=dataset.surveyed_customers,
            has_survey_rows=dataset.survey_rows is not None,
        )

    try:
        base = resolve(settings)
        base_vehicle = effective_vehicle(vehicle, overrides, base)
    except ValueError as exc:
        raise StudyError(f"baseline: {exc}") from None
    variants = [Variant(0, None, None, base, base_vehicle, True)]
    base_sim = _simulation_part(base)
    for factor in factors:
        for level in factor.levels:
            try:
                # Replaced on the unresolved settings, so that a variant of usage_model or
                # virtual_customers resolves as a campaign with that setting would.
                changed = resolve(dataclasses.replace(settings, **{factor.name: level}))
                car = effective_vehicle(vehicle, overrides, changed)
            except (SettingsError, ValueError, TypeError) as exc:
                raise StudyError(f"factor {factor.name}={_level_json(level)}: {exc}") from None
            # Reuse the baseline's simulations whenever nothing the simulations read changed
            # (a population-only factor, or a level equal to the baseline's value).
            same = _simulation_part(changed) == base_sim and car == base_vehicle
            variants.append(
                Variant(len(variants), factor.name, level, changed, car, simulates=not same)
            )
    return StudyPlan(
        region=dataset.name,
        seed=seed,
        factors=tuple(factors),
        variants=tuple(variants),
        vehicle_overrides=overrides,
    )


# -- running -----------------------------------------------------------------------------------
def variant_result(
    plan: StudyPlan,
    variant: Variant,
    dataset: RegionDataset,
    simulations: SimulationBlock,
    *,
    population_progress: Callable[[str, int, int], None] | None = None,
) -> CampaignResult:
    """Build one variant's campaign result from its simulations (the baseline's if it reuses them).

    The result is the one `roadload.run_campaign` gives for the variant's settings and the
    study's seed, vehicle and overrides (provenance aside).
    """
    return build_result(
        dataset,
        variant.vehicle,
        variant.settings,
        plan.seed,
        simulations,
        vehicle_overrides=plan.vehicle_overrides or None,
        provenance={"study_variant": variant.index, "study_label": variant.label},
        population_progress=population_progress,
    )


@dataclass(frozen=True)
class Study:
    """A finished study: its plan, every variant's result and the study.json document."""

    plan: StudyPlan
    results: dict[int, CampaignResult]
    document: dict[str, Any]


def run_study(
    dataset: RegionDataset,
    vehicle: Vehicle,
    settings: CampaignSettings,
    seed: int,
    factors: Sequence[Factor],
    *,
    vehicle_overrides: Mapping[str, Any] | None = None,
    reference: CampaignResult | None = None,
    workers: int = 1,
    progress: ProgressCallback | None = None,
    population_progress: Callable[[str, int, int], None] | None = None,
) -> Study:
    """Plan and run a whole study in this process (and ``workers`` simulation processes).

    Parameters
    ----------
    dataset, vehicle, settings, seed, factors, vehicle_overrides
        As for `plan_study`.
    reference : CampaignResult, optional
        A campaign to report each variant's life ratio against (e.g. region A's baseline for a
        study of region B).
    workers : int
        Processes for the simulations of each simulating variant, one variant after another.
    progress : callable, optional
        Called with the number of profiles finished (`StudyPlan.profiles` in all).
    population_progress : callable, optional
        Called as ``(stage, done, total)`` over the population stages of all variants.

    Returns
    -------
    Study
    """
    plan = plan_study(
        dataset, vehicle, settings, seed, factors, vehicle_overrides=vehicle_overrides
    )
    blocks: dict[int, SimulationBlock] = {}
    for variant in plan.simulating:
        blocks[variant.index] = run_simulations(
            dataset, variant.vehicle, variant.settings, seed, workers=workers, progress=progress
        )
    results: dict[int, CampaignResult] = {}
    total = len(plan.variants)
    for done, variant in enumerate(plan.variants):
        block = blocks[variant.index if variant.simulates else 0]
        results[variant.index] = variant_result(plan, variant, dataset, block)
        if population_progress is not None:
            population_progress("variant", done + 1, total)
    return Study(plan, results, study_document(plan, results, reference=reference))


# -- the document ------------------------------------------------------------------------------
def _replicates(result: CampaignResult, criterion: str, replicates: int) -> npt.NDArray[np.float64]:
    s = result.settings
    n, m = s.simulations_per_situation, result.population.usage.shape[0]
    plan = campaign_bootstrap_plan(result.seed, n, m, replicates, s.design_quantile)
    return bootstrap_quantile(
        result.simulations.damage[criterion],
        result.customer_simulation,
        result.population.usage,
        result.scale,
        s.design_quantile,
        plan,
    )


def _paired(a: CampaignResult, b: CampaignResult) -> bool:
    # One bootstrap plan for both (same seed, sizes and quantile) and the same streams: the
    # resampling of the two is then the same draw, i.e. paired.
    sa, sb = a.settings, b.settings
    return (
        a.seed == b.seed
        and a.random_streams == b.random_streams
        and sa.simulations_per_situation == sb.simulations_per_situation
        and a.population.usage.shape == b.population.usage.shape
        and sa.design_quantile == sb.design_quantile
    )


def _design(result: CampaignResult, criterion: str) -> float:
    return float(np.quantile(result.customers[criterion], result.settings.design_quantile))


def _ratio(
    num: npt.NDArray[np.float64],
    den: npt.NDArray[np.float64],
    value: float,
    level: float,
    paired: bool,
) -> dict[str, Any]:
    iv = percentile_interval(value, num / den, level)
    return {
        "value": value,
        "low": iv.low,
        "high": iv.high,
        "confidence_level": level,
        "paired": paired,
    }


def _elasticity(baseline_value: Any, level: Any, ratio: float) -> float | None:
    # d log D / d log level, as a secant between the baseline and the level: numbers only,
    # both positive and different (a factor whose baseline is 0, like tyre_envelope_m, has none).
    if not (_is_number(baseline_value) and _is_number(level)):
        return None
    x0, x1 = float(baseline_value), float(level)
    if x0 <= 0 or x1 <= 0 or x0 == x1 or not ratio > 0:
        return None
    return math.log(ratio) / math.log(x1 / x0)


def _quantiles(result: CampaignResult) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    q = result.settings.design_quantile
    keys = [quantile_key(x) for x in TABLE_QUANTILES]
    for c, table in result.quantiles.items():
        row = {k: float(table[k]) for k in keys if k in table}
        row[quantile_key(q)] = _design(result, c)
        out[c] = row
    return out


def _reference_check(baseline: CampaignResult, reference: CampaignResult) -> None:
    # Pseudo-damages of different β are in different units: no ratio between them.
    a, b = baseline.settings.basquin_beta, reference.settings.basquin_beta
    if a != b:
        raise StudyError(f"the reference's basquin_beta differs from the study's ({b} vs {a})")
    missing = [c for c in baseline.settings.criteria if c not in reference.settings.criteria]
    if missing:
        raise StudyError(f"the reference has no criterion {missing[0]!r}")


def study_document(
    plan: StudyPlan,
    results: Mapping[int, CampaignResult],
    *,
    reference: CampaignResult | None = None,
    reference_name: str | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Return the study.json document of a plan whose variants have all been built.

    For each variant and criterion: its quantiles, the ratio of its design quantile to the
    baseline's with a bootstrap interval (paired when the two share the plan: same population
    size and design quantile — the usual case), the elasticity d log D / d log level for a
    numeric factor, and with a ``reference`` the life ratio of its design customer to the
    reference's, ``L / L_ref = (mileage / mileage_ref) · D_ref / D`` (a damage at the
    reference's target mileage is reached after that many more or fewer km). ``ranking`` lists
    the factors by their largest |log ratio| per criterion.

    Raises
    ------
    StudyError
        When a variant's result is missing, or the reference's β or criteria differ.
    """
    missing = [v.index for v in plan.variants if v.index not in results]
    if missing:
        raise StudyError(f"no result for variant {missing[0]}")
    base_variant = plan.baseline
    base = results[0]
    s = base.settings
    level = s.confidence_level
    b = s.bootstrap_replicates
    criteria = list(s.criteria)
    if reference is not None:
        _reference_check(base, reference)
    # Every variant's replicates with the baseline's B, so that the ratio pairs replicate with
    # replicate (a variant of bootstrap_replicates changes its own interval, not this one's B).
    base_reps = {c: _replicates(base, c, b) for c in criteria}
    ref_reps = (
        {c: _replicates(reference, c, b) for c in criteria} if reference is not None else None
    )

    def life_ratio(r: CampaignResult, reps: Mapping[str, npt.NDArray[np.float64]]) -> Any:
        if reference is None or ref_reps is None:
            return None
        paired = _paired(r, reference)
        miles = r.settings.mileage_km / reference.settings.mileage_km
        out = {}
        for c in criteria:
            value = miles * _design(reference, c) / _design(r, c)
            out[c] = _ratio(miles * ref_reps[c], reps[c], value, level, paired)
        return out

    baseline_doc: dict[str, Any] = {
        "variant": 0,
        "quantiles": _quantiles(base),
        "design_quantile_interval": {
            c: iv.to_dict() | {"quantile": s.design_quantile}
            for c, iv in base.design_quantile_interval.items()
        },
    }
    if reference is not None:
        baseline_doc["life_ratio_to_reference"] = life_ratio(base, base_reps)
    rows: list[dict[str, Any]] = []
    largest: dict[str, dict[str, float]] = {c: {} for c in criteria}
    for variant in plan.variants[1:]:
        r = results[variant.index]
        assert variant.factor is not None
        reps = {c: _replicates(r, c, b) for c in criteria}
        paired = _paired(r, base)
        ratio, elasticity = {}, {}
        for c in criteria:
            value = _design(r, c) / _design(base, c)
            ratio[c] = _ratio(reps[c], base_reps[c], value, level, paired)
            baseline_value = getattr(base_variant.settings, variant.factor)
            elasticity[c] = _elasticity(baseline_value, variant.level, value)
            effect = abs(math.log(value)) if value > 0 else math.inf
            largest[c][variant.factor] = max(largest[c].get(variant.factor, 0.0), effect)
        row: dict[str, Any] = {
            "name": variant.factor,
            "level": variant.level_json,
            "label": variant.label,
            "variant": variant.index,
            "simulates": variant.simulates,
            "quantiles": _quantiles(r),
            "design_quantile_interval": {
                c: iv.to_dict() | {"quantile": r.settings.design_quantile}
                for c, iv in r.design_quantile_interval.items()
            },
            "ratio": ratio,
            "elasticity": elasticity,
        }
        if reference is not None:
            row["life_ratio_to_reference"] = life_ratio(r, reps)
        rows.append(row)
    ranking = {c: sorted(largest[c], key=lambda name: (-largest[c][name], name)) for c in criteria}
    prov = {"package": "roadload", "version": __version__, "dataset_source": base.dataset.source}
    prov.update(provenance or {})
    return {
        "schema_version": SCHEMA_VERSION,
        "kind": STUDY_KIND,
        "region": plan.region,
        "seed": plan.seed,
        "settings": s.to_dict(),
        "vehicle": base.vehicle.to_dict(),
        "vehicle_overrides": dict(plan.vehicle_overrides),
        "design_quantile": s.design_quantile,
        "criteria": criteria,
        "baseline": baseline_doc,
        "factors": rows,
        "ranking": ranking,
        "reference": (
            None
            if reference is None
            else {
                "name": reference_name or reference.region,
                "region": reference.region,
                "seed": reference.seed,
                "settings": reference.settings.to_dict(),
            }
        ),
        "plan": plan.to_dict(),
        "provenance": prov,
    }
