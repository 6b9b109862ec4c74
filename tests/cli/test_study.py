"""``roadload study run``: the study.json it writes, and its refusals."""

from __future__ import annotations

import json

import pytest

from roadload import CampaignResult
from roadload_cli.main import main

SMALL = [
    "--region",
    "A",
    "--simulations-per-situation",
    "2",
    "--profile-length-km",
    "0.5",
    "--virtual-customers",
    "100",
    "--bootstrap-replicates",
    "50",
    "--seed",
    "4",
    "--workers",
    "1",
]


def test_study_equals_the_campaign_of_each_variant(tmp_path, capsys):
    # The check: a study whose factors include the tyre factor 1.25 gives exactly the
    # quantiles of `roadload campaign run --tyre-stiffness-factor 1.25` with the same seed.
    study_json = tmp_path / "study.json"
    variants = tmp_path / "variants"
    variants.mkdir()
    code = main(
        [
            "study",
            "run",
            *SMALL,
            "--factor",
            "tyre_stiffness_factor=1.25",
            "--factor",
            "usage_concentration=5",
            "--variants-dir",
            str(variants),
            "--out",
            str(study_json),
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "tyre_stiffness_factor=1.25" in printed and "ranking" in printed
    doc = json.loads(study_json.read_text())
    campaign_json = tmp_path / "campaign.json"
    assert (
        main(
            [
                "campaign",
                "run",
                *SMALL,
                "--tyre-stiffness-factor",
                "1.25",
                "--quiet",
                "--out",
                str(campaign_json),
            ]
        )
        == 0
    )
    campaign = json.loads(campaign_json.read_text())
    row = next(r for r in doc["factors"] if r["name"] == "tyre_stiffness_factor")
    for c, table in campaign["quantiles"].items():
        for key, value in table.items():
            assert row["quantiles"][c][key] == value
    # Each variant's result.json is a campaign result of its own.
    saved = CampaignResult.load(variants / f"variant_{row['variant']:02d}.json")
    assert saved.quantiles == campaign["quantiles"]
    assert saved.settings.tyre_stiffness_factor == 1.25


def test_study_with_a_reference_reports_life_ratios(tmp_path):
    reference = tmp_path / "reference.json"
    assert main(["campaign", "run", *SMALL, "--quiet", "--out", str(reference)]) == 0
    out = tmp_path / "study.json"
    code = main(
        [
            "study",
            "run",
            *SMALL,
            "--quiet",
            "--factor",
            "mileage_km=100000",
            "--reference",
            str(reference),
            "--out",
            str(out),
        ]
    )
    assert code == 0
    doc = json.loads(out.read_text())
    assert doc["reference"]["name"] == str(reference)
    # The reference is the baseline itself: life ratio 1, and halving the mileage halves the
    # damage but not the life.
    for r in doc["baseline"]["life_ratio_to_reference"].values():
        assert r["value"] == pytest.approx(1.0, rel=1e-12)
    for r in doc["factors"][0]["life_ratio_to_reference"].values():
        assert r["value"] == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--factor", "nonsense=1"], "not a campaign setting"),
        (["--factor", "theta_min=-1"], "theta_min=-1.0"),
        (["--factor", "roads_per_situation=8"], "roads_per_situation"),
        ([], "at least one --factor"),
    ],
)
def test_refusals_are_one_line_with_exit_2(tmp_path, capsys, args, words):
    out = tmp_path / "study.json"
    code = main(["study", "run", *SMALL, "--quiet", *args, "--out", str(out)])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err
    assert not out.exists()
