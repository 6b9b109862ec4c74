import json
from pathlib import Path

import numpy as np
import pytest

from roadload._datasets import DatasetError, RegionDataset, reference_region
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
