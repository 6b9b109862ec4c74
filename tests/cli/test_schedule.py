"""``roadload schedule``: schedule.json, its table, the library's own numbers, and refusals."""

from __future__ import annotations

import hashlib
import json

import pytest

from roadload import (
    SITUATIONS,
    CampaignResult,
    parse_event,
    plan_schedule,
    regenerate_road,
    write_profile_csv,
)
from roadload_cli.main import main

SMALL = [
    "--region",
    "A",
    "--simulations-per-situation",
    "3",
    "--profile-length-km",
    "1",
    "--virtual-customers",
    "300",
    "--bootstrap-replicates",
    "50",
    "--seed",
    "5",
    "--workers",
    "1",
]
EVENTS = ["country=C:1:4@60", "rough=E:0.5:2@30,payload=100%,lap_km=0.8", "smooth=A@100"]
CONTRACT_KEYS = {"events", "target", "achieved", "test_km", "equivalence_ratio", "slopes"}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    path = tmp_path_factory.mktemp("campaign") / "result.json"
    assert main(["campaign", "run", *SMALL, "--quiet", "--out", str(path)]) == 0
    return path


def _run(argv):
    """Return main's exit code, also for argparse's own refusals (which exit)."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def test_schedule_json_is_the_librarys_schedule(campaign, tmp_path, capsys):
    out = tmp_path / "schedule.json"
    argv = ["schedule", "--result", str(campaign), "--out", str(out), "--slopes", "3,9"]
    for text in EVENTS:
        argv += ["--event", text]
    assert main([*argv, "--weight", "unsprung_acceleration=2"]) == 0
    printed = capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert CONTRACT_KEYS <= doc.keys()
    for ev in doc["events"]:
        assert {"name", "speed_kmh", "payload", "lap_km", "repetitions", "damage"} <= ev.keys()
    # The same inputs through the library give the same document, number for number.
    digest = hashlib.sha256(campaign.read_bytes()).hexdigest()
    expected = plan_schedule(
        CampaignResult.load(campaign),
        [parse_event(text) for text in EVENTS],
        slopes=(3.0, 9.0),
        weights={"unsprung_acceleration": 2.0},
        provenance={"result_file": campaign.name, "result_sha256": digest},
    ).to_dict()
    assert doc == json.loads(json.dumps(expected))
    assert doc["campaign"]["result_sha256"] == digest
    assert doc["weights"] == {"sprung_acceleration": 1.0, "unsprung_acceleration": 2.0}
    # The table: every event's laps and km, the test km, a ratio row per criterion.
    for ev in doc["events"]:
        assert any(
            line.split()[:2] == [ev["name"], str(ev["repetitions"])]
            for line in printed.splitlines()
        )
    assert f"equivalence ratio {doc['equivalence_ratio']:.3g}" in printed
    assert "beta=6" in printed and "beta=3" in printed and "beta=9" in printed
    for c in doc["criteria"]:
        assert f"{doc['ratio'][c]:.4f}" in printed


def test_the_target_customers_roads_through_the_cli(campaign, tmp_path, capsys):
    # The acceptance check of tests/core/test_schedule.py, end to end through the commands:
    # the customer-mode target customer's own 15 roads recover its target within 1 %.
    result = CampaignResult.load(campaign)
    idx = result.quantile_customer(result.settings.design_quantile, result.settings.criteria[0])
    sim = int(result.customer_simulation[idx])
    argv = ["schedule", "--result", str(campaign), "--quiet"]
    for j, situation in enumerate(SITUATIONS):
        _, _, speed, profile = regenerate_road(result.dataset, result.settings, 5, sim, j)
        road = tmp_path / f"road{j:02d}.csv"
        write_profile_csv(road, profile.heights, profile.spatial_step_m)
        argv += ["--event", f"s{j:02d}={road}@{speed!r},payload={situation.payload}"]
    out = tmp_path / "own.json"
    assert main([*argv, "--out", str(out)]) == 0
    assert capsys.readouterr().out == ""
    doc = json.loads(out.read_text())
    assert doc["target_customer"]["index"] == idx
    for c in doc["criteria"]:
        assert abs(doc["ratio"][c] - 1.0) <= 0.01
        for block in doc["slopes"].values():
            assert abs(block["ratio"][c] - 1.0) <= 0.01
        total = sum(ev["repetitions"] * ev["damage"][c] for ev in doc["events"])
        assert doc["achieved"][c] == total


def test_envelope_mode_and_quantile(campaign, tmp_path, capsys):
    out = tmp_path / "env.json"
    argv = ["schedule", "--result", str(campaign), "--target", "envelope", "--quantile", "0.9"]
    assert main([*argv, "--event", EVENTS[0], "--event", EVENTS[1], "--out", str(out)]) == 0
    assert "envelope" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    result = CampaignResult.load(campaign)
    assert doc["target_mode"] == "envelope" and doc["quantile"] == 0.9
    for c in doc["criteria"]:
        assert doc["target"][c] == result.quantiles[c]["0.9"]


def _without_spectra(campaign, tmp_path):
    doc = json.loads(campaign.read_text())
    doc.pop("spectra")
    path = tmp_path / "old.json"
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        ([], "at least one --event"),
        (["--event", "a=C@40", "--event", "a=D@40"], "'a' is used twice"),
        (["--event", "a=C"], "ROAD@SPEED_KMH"),
        (["--event", "a=C@40,payload=75%"], "payload must be one of"),
        (["--event", "a=nowhere.csv@40"], "no such file"),
        (["--event", "a=C@40", "--quantile", "1.5"], "strictly between 0 and 1"),
        (["--event", "a=C@40", "--target", "worst"], "invalid choice"),
        (["--event", "a=C@40", "--slopes", "3,-1"], "positive"),
        (["--event", "a=C@40", "--weight", "tyre"], "CRITERION=WEIGHT"),
        (["--event", "a=C@40", "--weight", "tyre_force=1"], "not a criterion of the campaign"),
        (
            ["--event", "a=C@40", "--weight", "tyre_force=1", "--weight", "tyre_force=2"],
            "given once",
        ),
    ],
)
def test_refusals_are_one_line_with_exit_2(campaign, tmp_path, capsys, extra, words):
    out = tmp_path / "schedule.json"
    code = _run(["schedule", "--result", str(campaign), *extra, "--out", str(out)])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err, err
    assert not out.exists()


def test_a_result_without_spectra_or_missing_is_refused(campaign, tmp_path, capsys):
    out = tmp_path / "schedule.json"
    old = _without_spectra(campaign, tmp_path)
    assert main(["schedule", "--result", str(old), "--event", "a=C@40", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "re-run the campaign" in err
    gone = tmp_path / "gone.json"
    assert main(["schedule", "--result", str(gone), "--event", "a=C@40", "--out", str(out)]) == 2
    assert "no such file" in capsys.readouterr().err
    missing_dir = tmp_path / "no" / "schedule.json"
    argv = ["schedule", "--result", str(campaign), "--event", "a=C@40", "--out", str(missing_dir)]
    assert main(argv) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not out.exists()
