import dataclasses

import numpy as np
import pytest

from roadload._campaign import SimulationBlock
from roadload._datasets import reference_region
from roadload._life import ComparisonError, compare, mean_fatigue_life
from roadload._quarter_car import DEFAULT_VEHICLE
from roadload._result import CampaignResult, build_result
from roadload._settings import CampaignSettings

N, M = 12, 300


def synthetic(seed: int, factor: float = 1.0, **changes: object) -> CampaignResult:
    """A result built from lognormal 'simulations' (the population layer does not care)."""
    dataset = reference_region("A")
    settings = CampaignSettings(
        simulations_per_situation=N,
        profile_length_km=1.0,
        virtual_customers=M,
        bootstrap_replicates=200,
        **changes,
    ).resolved(surveyed_customers=M, has_survey_rows=False)
    rng = np.random.default_rng(1000 + seed)
    damage = {c: factor * rng.lognormal(3.0, 1.0, size=(N, 15)) for c in settings.criteria}
    block = SimulationBlock(
        indices=np.arange(N),
        damage=damage,
        s0=np.ones((N, 15)),
        theta=np.ones((N, 15)),
        speed_kmh=np.ones((N, 15)),
    )
    return build_result(dataset, DEFAULT_VEHICLE, settings, seed, block)


def test_life_formula() -> None:
    d = np.arange(1.0, 101.0)
    life = mean_fatigue_life(d, target=50.0, mileage_km=1000.0, quantiles=(0.5, 0.99))
    assert life["0.5"] == pytest.approx(50.0 / np.quantile(d, 0.5) * 1000.0)
    assert life["0.99"] < life["0.5"]


def test_reference_life_at_design_quantile_is_the_mileage() -> None:
    a = synthetic(1)
    cmp = compare({"a": a}, "a")
    t = cmp.tables[0]
    assert t.life_km["0.99"] == pytest.approx(200_000.0)
    assert t.design_ratio.estimate == pytest.approx(1.0)
    assert cmp.target == pytest.approx(np.quantile(a.customers["sprung_acceleration"], 0.99))


def test_paired_variant_ratio_is_exact() -> None:
    """Same seed, twice the damage everywhere: every paired replicate ratio is exactly 2."""
    a, a2 = synthetic(1), synthetic(1, factor=2.0)
    t = compare({"a": a, "a2": a2}, "a").tables[1]
    assert t.paired
    assert t.design_ratio.estimate == pytest.approx(2.0)
    assert t.design_ratio.low == pytest.approx(2.0) and t.design_ratio.high == pytest.approx(2.0)
    assert t.design_life_km.estimate == pytest.approx(100_000.0)
    assert t.life_km["0.5"] == pytest.approx(compare({"a": a}, "a").tables[0].life_km["0.5"] / 2)


def test_independent_populations_get_a_wide_interval() -> None:
    a, b = synthetic(1), synthetic(2, factor=3.0)
    t = compare({"a": a, "b": b}, "a").tables[1]
    assert not t.paired
    assert t.design_ratio.low < t.design_ratio.estimate < t.design_ratio.high
    assert t.design_life_km.low < t.design_life_km.estimate < t.design_life_km.high


def test_mismatches_are_refused() -> None:
    a = synthetic(1)
    with pytest.raises(ComparisonError, match="mileage_km differs"):
        compare({"a": a, "b": synthetic(2, mileage_km=1000.0)}, "a")
    with pytest.raises(ComparisonError, match="basquin_beta differs"):
        compare({"a": a, "b": synthetic(2, basquin_beta=4.0)}, "a")
    with pytest.raises(ComparisonError, match="criteria differs"):
        compare({"a": a, "b": synthetic(2, criteria=("sprung_acceleration",))}, "a")
    with pytest.raises(ComparisonError, match="no criterion"):
        compare({"a": a}, "a", criterion="suspension_travel")
    with pytest.raises(ComparisonError, match="not among"):
        compare({"a": a}, "z")


def test_result_json_round_trip(tmp_path) -> None:
    a = synthetic(3)
    path = tmp_path / "r.json"
    a.save(path)
    b = CampaignResult.load(path)
    assert b.to_dict() == a.to_dict()
    assert dataclasses.asdict(b.settings) == dataclasses.asdict(a.settings)
