"""Report of a proving-ground schedule: content, self-containment, CSVs equal to schedule.json."""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

from roadload import declared_settings
from roadload_service.reports.document import cell_text
from tests.service.api.conftest import Actor, StrictClient, assert_problem
from tests.service.reports.test_reports import _get, _row, _self_contained, _text, _zip
from tests.service.schedules import conftest as schedules
from tests.service.schedules.conftest import API, Succeeded
from tests.service.schedules.test_schedules import create, run

# The schedule tests' fixtures under names of their own (the reports' conftest already has a
# `run_inline`, the campaigns' one): a succeeded campaign, and the inline schedule runner.
schedule_campaign = schedules.campaign
run_schedule_inline = schedules.run_inline

SCHEDULES = f"{API}/schedules"


def _doc(client: StrictClient, actor: Actor, schedule_id: int) -> dict[str, Any]:
    response = client.get(f"{SCHEDULES}/{schedule_id}/results", headers=actor.headers)
    assert response.status_code == 200, response.text
    doc: dict[str, Any] = response.json()
    return doc


def _blocks(doc: dict[str, Any]) -> list[tuple[float, dict[str, Any]]]:
    """The slopes the report lists, as the dashboard does: the campaign's β, then the others."""
    beta = float(doc["beta"])
    top = {k: doc[k] for k in ("target", "achieved", "ratio")}
    return [(beta, top)] + [(float(k), b) for k, b in doc["slopes"].items() if float(k) != beta]


def test_schedule_report(
    client: StrictClient,
    viewer: Actor,
    schedule_campaign: Succeeded,
    run_schedule_inline: Callable[[int], None],
) -> None:
    owner = schedule_campaign.owner
    got = run(client, owner, run_schedule_inline, schedule_campaign.id, name="Track week")
    sid = int(got["id"])
    doc = _doc(client, owner, sid)
    html = _get(
        client,
        viewer,
        f"{SCHEDULES}/{sid}/report.html",
        "text/html",
        f"schedule{sid}_report.html",
    ).decode("utf-8")
    links = _self_contained(html)
    text = _text(html)

    # Header: the schedule, its campaign with region and seed, the target, who and when.
    assert f"Schedule #{sid} Track week" in text
    assert f"#{schedule_campaign.id} A" in text and "A v1" in text
    assert re.search(r"seed\s+11\b", text)
    assert re.search(r"target mode\s+customer\b", text)
    assert re.search(rf"quantile q\s+{re.escape(cell_text(float(doc['quantile'])))}\s", text)
    customer = doc["target_customer"]
    assert f"virtual customer {customer['index']} " in text
    assert owner.user.username in text
    assert got["created_at"][:10] in text

    # Events: road and source, speed, payload, lap km, laps and km, rounded as reports round.
    for event in doc["events"]:
        km = int(event["repetitions"]) * float(event["lap_km"])
        cells = [
            event["name"],
            event["road"],
            cell_text(event["source"]),
            cell_text(float(event["speed_kmh"])),
            event["payload"],
            cell_text(float(event["lap_km"])),
            str(event["repetitions"]),
            cell_text(km),
        ]
        assert re.search(r"\s+".join(re.escape(c) for c in cells), text), cells
    # Ratios per criterion and slope; totals; the method sentence.
    for criterion in doc["criteria"]:
        for beta, block in _blocks(doc):
            row = [criterion, cell_text(beta)] + [
                cell_text(float(block[k][criterion])) for k in ("target", "achieved", "ratio")
            ]
            cells = [re.escape(c) for c in row]
            cells.insert(2, "(?:exact rainflow|spectra)")
            assert re.search(r"\s+".join(cells), text), row
    for item, key in (
        ("test km", "test_km"),
        ("target mileage (km)", "mileage_km"),
        ("equivalence ratio (mileage / test km)", "equivalence_ratio"),
    ):
        assert re.search(rf"{re.escape(item)}\s+{re.escape(cell_text(float(doc[key])))}", text)
    assert " ".join(doc["method"].split()) in " ".join(text.split())
    # The campaign's settings as run, every declared one described.
    for declared in declared_settings():
        assert declared.name in text and declared.info.help in text, declared.name

    # One log-log figure per criterion, two step lines (target, schedule): a step line through
    # n points has 2n - 1 vertices, n being the levels with a cycle (a log axis shows no 0).
    for criterion in doc["criteria"]:
        spectrum = doc["spectra"][criterion]
        counts = []
        for key in ("target_exceedance", "schedule_exceedance"):
            n = sum(
                1
                for c, r in zip(spectrum[key], spectrum["edges"], strict=True)
                if float(c) > 0 and float(r) > 0
            )
            counts.append(2 * n - 1)
        assert links.polylines[f"figure-spectra_{criterion}"] == counts, criterion
        assert f"target: {criterion}" in text and f"schedule: {criterion}" in text


def test_schedule_tables_equal_the_document(
    client: StrictClient,
    viewer: Actor,
    schedule_campaign: Succeeded,
    run_schedule_inline: Callable[[int], None],
) -> None:
    owner = schedule_campaign.owner
    sid = int(
        run(client, owner, run_schedule_inline, schedule_campaign.id, target="envelope")["id"]
    )
    doc = _doc(client, owner, sid)
    content = _get(
        client,
        viewer,
        f"{SCHEDULES}/{sid}/tables.zip",
        "application/zip",
        f"schedule{sid}_tables.zip",
    )
    tables = _zip(content)
    assert {"summary", "totals", "events", "ratios", "lap_damage", "settings", "vehicle"} <= {
        name.removesuffix(".csv") for name in tables
    }
    # Envelope: no single target customer, so no table of its situations.
    assert "target_customer.csv" not in tables

    # Every number unrounded: equal to schedule.json's, not close.
    for event in doc["events"]:
        row = _row(tables["events.csv"], event["name"])
        assert row["road"] == event["road"] and row["payload"] == event["payload"]
        assert float(row["speed (km/h)"]) == event["speed_kmh"]
        assert float(row["lap (km)"]) == event["lap_km"]
        assert int(row["laps"]) == event["repetitions"]
        assert float(row["km"]) == event["repetitions"] * event["lap_km"]
        assert float(row["laps (continuous)"]) == event["repetitions_continuous"]
        damage = _row(tables["lap_damage.csv"], event["name"])
        for criterion in doc["criteria"]:
            assert float(damage[criterion]) == event["damage"][criterion]
    header, *rows = tables["ratios.csv"]
    by_key = {(r[0], float(r[1])): dict(zip(header, r, strict=True)) for r in rows}
    expected = {(c, b): block for c in doc["criteria"] for b, block in _blocks(doc)}
    assert by_key.keys() == expected.keys()
    for (criterion, beta), block in expected.items():
        row = by_key[(criterion, beta)]
        for key in ("target", "achieved", "ratio"):
            assert float(row[key]) == block[key][criterion], (criterion, beta, key)
    totals = {r[0]: r[1] for r in tables["totals.csv"][1:]}
    assert float(totals["test km"]) == doc["test_km"]
    assert float(totals["target mileage (km)"]) == doc["mileage_km"]
    assert float(totals["equivalence ratio (mileage / test km)"]) == doc["equivalence_ratio"]
    summary = {r[0]: r[1] for r in tables["summary.csv"][1:]}
    assert summary["target mode"] == "envelope"
    assert float(summary["quantile q"]) == doc["quantile"]
    assert int(summary["seed"]) == doc["campaign"]["seed"]
    settings = {r[0]: r[3] for r in tables["settings.csv"][1:]}
    assert float(settings["mileage_km"]) == doc["campaign"]["settings"]["mileage_km"]
    provenance = {r[0]: r[1] for r in tables["provenance.csv"][1:]}
    assert provenance["provenance: settings_sha256"] == doc["campaign"]["settings_sha256"]
    assert int(provenance["provenance: schedule_id"]) == sid


def test_schedule_report_refusals(
    client: StrictClient, viewer: Actor, schedule_campaign: Succeeded
) -> None:
    queued = int(create(client, schedule_campaign.owner, schedule_campaign.id)["id"])
    missing = queued + 10_000
    for leaf in ("report.html", "tables.zip"):
        assert_problem(
            client.get(f"{SCHEDULES}/{queued}/{leaf}", headers=viewer.headers), 409, "succeeded"
        )
        assert_problem(
            client.get(f"{SCHEDULES}/{missing}/{leaf}", headers=viewer.headers), 404, str(missing)
        )
