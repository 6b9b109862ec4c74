import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from roadload._datasets import (
    S0_MEAN_BOUNDS_M3,
    S0_STD_MAX_RATIO,
    DatasetError,
    RegionDataset,
    reference_region,
)
from roadload._road import ISO_CLASS_BOUNDS, ISO_CLASS_GEOMETRIC_MEAN, iso8608_class
from roadload._situations import SITUATIONS

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data" / "reference_campaign.json"


def test_packaged_copy_carries_the_paper_tables() -> None:
    a = reference_region("A")
    assert a.surveyed_customers == 2000
    assert a.road_types["city"].s0_mean == pytest.approx(114.38e-6)
    assert a.road_types["off_road"].theta_mean == 1.98
    assert a.usage_percent["city"]["0%"] == 20.6
    b = reference_region("B")
    assert b.surveyed_customers == 500
    assert b.road_types["city"].theta_mean == 0.62
    assert b.usage_vector().sum() == pytest.approx(100.0, abs=0.1)
    if SHARED.exists():  # the team's copy: the packaged one must not drift from it
        shared = json.loads(SHARED.read_text())
        for name in ("A", "B"):
            assert (
                RegionDataset.from_dict(name, shared["regions"][name]).to_dict()
                == reference_region(name).to_dict()
            )


def test_situation_order_is_road_type_major() -> None:
    assert [s.key for s in SITUATIONS[:4]] == ["city:0%", "city:50%", "city:100%", "country:0%"]
    assert len(SITUATIONS) == 15


def test_round_trip() -> None:
    a = reference_region("A")
    again = RegionDataset.from_dict("A", json.loads(json.dumps(a.to_dict())))
    assert again.to_dict() == a.to_dict()


def _doc() -> dict:
    return reference_region("A").to_dict()


def test_usage_must_sum_to_100() -> None:
    doc = _doc()
    doc["usage_percent"]["city"]["0%"] += 0.5
    with pytest.raises(DatasetError, match=r"sums to 100\.5"):
        RegionDataset.from_dict("A", doc)


def test_missing_and_bad_values_are_named() -> None:
    doc = _doc()
    del doc["road_types"]["highway"]["theta_std"]
    with pytest.raises(DatasetError, match="highway: missing theta_std"):
        RegionDataset.from_dict("A", doc)
    doc = _doc()
    doc["road_types"]["city"]["S0_mean"] = -1
    with pytest.raises(DatasetError, match="city"):
        RegionDataset.from_dict("A", doc)
    doc = _doc()
    doc["road_types"]["city"]["S0_mean"] = "rough"
    with pytest.raises(DatasetError):
        RegionDataset.from_dict("A", doc)
    doc = _doc()
    del doc["road_types"]["mountain"]
    with pytest.raises(DatasetError, match="mountain"):
        RegionDataset.from_dict("A", doc)


def test_survey_rows_are_checked() -> None:
    doc = _doc()
    rows = np.tile(reference_region("A").usage_vector(), (3, 1))
    rows[1, 0] += 1.0
    doc["survey_rows"] = rows.tolist()
    with pytest.raises(DatasetError, match="survey row 2"):
        RegionDataset.from_dict("A", doc)
    doc["survey_rows"] = rows[:, :14].tolist()
    with pytest.raises(DatasetError, match="respondents, 15"):
        RegionDataset.from_dict("A", doc)


def test_unknown_region() -> None:
    with pytest.raises(DatasetError, match="unknown region 'C'"):
        reference_region("C")


def test_s0_bounds_come_from_the_iso_classes() -> None:
    low, high = S0_MEAN_BOUNDS_M3
    assert low == 1e-8
    assert high == 524288e-6  # 4 × the lower bound of class H, exact
    # Class H closed like the others: its geometric mean is the log-centre of [lower, high].
    assert math.sqrt(ISO_CLASS_BOUNDS["H"][0] * high) == pytest.approx(
        ISO_CLASS_GEOMETRIC_MEAN["H"],
        rel=1e-15,  # a square root and a product: a few ulp
    )
    assert iso8608_class(math.nextafter(high, 0.0)) == "H"


def _with_s0(mean: float, std: float | None = None, road: str = "city") -> dict[str, Any]:
    doc = _doc()
    doc["road_types"][road]["S0_mean"] = mean
    if std is not None:
        doc["road_types"][road]["S0_std"] = std
    return doc


@pytest.mark.parametrize("mean", [S0_MEAN_BOUNDS_M3[0], S0_MEAN_BOUNDS_M3[1]])
def test_s0_mean_on_the_bounds_is_accepted(mean: float) -> None:
    dataset = RegionDataset.from_dict("A", _with_s0(mean, std=0.0, road="country"))
    assert dataset.road_types["country"].s0_mean == mean


@pytest.mark.parametrize(
    "mean",
    [
        math.nextafter(S0_MEAN_BOUNDS_M3[0], 0.0),
        math.nextafter(S0_MEAN_BOUNDS_M3[1], math.inf),
    ],
)
def test_s0_mean_just_outside_the_bounds_is_refused(mean: float) -> None:
    with pytest.raises(DatasetError, match=r"road_types\.country: S0_mean .* is outside"):
        RegionDataset.from_dict("A", _with_s0(mean, std=0.0, road="country"))


def test_s0_mean_typed_without_its_factor_1e6_is_refused() -> None:
    # Table 2 gives city S0 = 114.38·10⁻⁶ m³; here it was typed as 114.38 m³.
    with pytest.raises(DatasetError) as info:
        RegionDataset.from_dict("A", _with_s0(114.38))
    message = str(info.value)
    assert message.startswith("region A, road_types.city: S0_mean 114.38 m³ ")
    assert "(114380000·10⁻⁶ m³)" in message
    assert "ISO 8608 bounds 1e-08 to 0.524288 m³ (0.01 to 524288·10⁻⁶ m³" in message
    assert "needs the factor 1e-6" in message
    assert "\n" not in message


def test_s0_std_above_three_means_is_refused() -> None:
    mean = 114.38e-6
    assert S0_STD_MAX_RATIO == 3.0
    # exactly 3 × the mean is allowed ...
    ok = RegionDataset.from_dict("A", _with_s0(mean, std=3.0 * mean))
    assert ok.road_types["city"].s0_std == 3.0 * mean
    # ... one ulp more is not, and a std typed in 10⁻⁶ m³ against a mean in m³ neither.
    for std in (math.nextafter(3.0 * mean, math.inf), 44.98):
        with pytest.raises(DatasetError) as info:
            RegionDataset.from_dict("A", _with_s0(mean, std=std))
        message = str(info.value)
        assert message.startswith(f"region A, road_types.city: S0_std {std:.10g} m³ ")
        assert message.endswith("is more than 3 × S0_mean 0.00011438 m³ (114.38·10⁻⁶ m³)")


def test_stored_data_is_read_without_the_plausibility_bounds(tmp_path: Path) -> None:
    # A version or result accepted before the bounds existed: the guard is on new input, so
    # stored data outside it still loads (and simulates: S0 > 0 and finite is all it needs).
    wide = _with_s0(114.38e-6, std=4.0 * 114.38e-6)
    with pytest.raises(DatasetError, match="is more than 3"):
        RegionDataset.from_dict("A", wide)
    stored = RegionDataset.from_dict("A", wide, stored=True)
    assert stored.road_types["city"].s0_std == 4.0 * 114.38e-6
    # The checks the simulation needs still hold for stored data.
    broken = _with_s0(-1e-4)
    with pytest.raises(DatasetError, match="must be positive"):
        RegionDataset.from_dict("A", broken, stored=True)
    # A result embedding such a dataset loads.
    from roadload import DEFAULT_VEHICLE, CampaignResult, CampaignSettings, run_campaign

    settings = CampaignSettings(simulations_per_situation=2, profile_length_km=0.2)
    result = run_campaign(stored, DEFAULT_VEHICLE, settings, 3)
    result.save(tmp_path / "result.json")
    again = CampaignResult.load(tmp_path / "result.json")
    assert again.dataset.road_types["city"].s0_std == 4.0 * 114.38e-6


def test_reference_regions_pass_the_s0_checks() -> None:
    # The paper's tables, well inside: every S0 mean in classes A to D, and the widest
    # spread (region B off-road, std 1.29 × mean) far from the limit of 3.
    ratios = {}
    for name in ("A", "B"):
        for road, st in reference_region(name).road_types.items():
            assert iso8608_class(st.s0_mean) in "ABCD", (name, road)
            ratios[name, road] = st.s0_std / st.s0_mean
    assert max(ratios, key=ratios.__getitem__) == ("B", "off_road")
    assert max(ratios.values()) < 1.3
