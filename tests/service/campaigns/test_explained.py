"""Numbers explained (issue 15): life tables, life ratios, one colour per campaign, notation."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import roadload
from roadload_service.campaigns import plots
from roadload_service.campaigns.comparisons import life_ratio
from tests.service.api.conftest import Actor, StrictClient, assert_problem
from tests.service.campaigns.test_campaigns import API, results, run_campaign
from tests.service.campaigns.test_plots_and_comparisons import figure


@pytest.mark.parametrize(
    ("x", "text"),
    [
        (1.3345e12, "1.33·10¹²"),
        (1e11, "1.00·10¹¹"),
        (5e-7, "5.00·10⁻⁷"),
        (-2.5e5, "-2.50·10⁵"),
        (299.1595112, "299"),
        (1234.5, "1230"),
        (0.0123456, "0.0123"),
        (0.0, "0"),
    ],
)
def test_engineering_notation(x: float, text: str) -> None:
    assert plots.engineering(x) == text


def test_campaign_colours_are_stable_and_distinct() -> None:
    n = len(plots.CAMPAIGN_PALETTE)
    assert len(set(plots.CAMPAIGN_PALETTE)) == n
    assert [plots.campaign_color(i) for i in range(n)] == list(plots.CAMPAIGN_PALETTE)
    assert plots.campaign_color(7 + n) == plots.campaign_color(7)


def test_life_ratio_is_the_reciprocal_of_the_damage_ratio() -> None:
    got = life_ratio({"estimate": 50.0, "low": 40.0, "high": 80.0, "confidence_level": 0.95})
    assert got == {"estimate": 0.02, "low": 1 / 80, "high": 1 / 40, "confidence_level": 0.95}


def test_life_table_against_its_own_and_a_reference_target(
    client: StrictClient, engineer: Actor, viewer: Actor, run_inline: Callable[[int], None]
) -> None:
    a = run_campaign(client, engineer, run_inline, name="A")
    b = run_campaign(client, engineer, run_inline, region="B", name="B")
    far = run_campaign(client, engineer, run_inline, mileage_km=100_000)
    url = f"{API}/campaigns/{b['id']}/life"

    own = client.get(url, headers=viewer.headers)
    assert own.status_code == 200, own.text
    t = own.json()
    assert t["criterion"] == "sprung_acceleration" and t["design_quantile"] == 0.99
    assert t["damage_unit"] == "(m/s²)^6"
    # Against its own D(0.99), the design customer lives exactly the target mileage.
    assert t["own"]["life_km"]["0.99"] == pytest.approx(200_000.0)
    assert t["reference"]["campaign_id"] == b["id"] and t["life_ratio"] == pytest.approx(1.0)

    doc_a, doc_b = results(client, engineer, a["id"]), results(client, engineer, b["id"])
    target = float(np.quantile(doc_a["customers"]["unsprung_acceleration"], 0.99))
    got = client.get(
        url,
        params={"reference_campaign_id": a["id"], "criterion": "unsprung_acceleration"},
        headers=viewer.headers,
    ).json()
    assert got["reference"]["target_damage"] == pytest.approx(target)
    assert got["reference"]["label"] == f"#{a['id']} A"
    assert got["reference"]["color"] == plots.campaign_color(a["id"])
    expected = roadload.mean_fatigue_life(
        doc_b["customers"]["unsprung_acceleration"], target, 200_000.0
    )
    assert got["reference"]["life_km"] == pytest.approx(expected)
    # B's roads are rougher: its design customer lives less than A's, on A's target.
    assert 0 < got["life_ratio"] < 1
    assert got["life_ratio"] == pytest.approx(got["reference"]["design_life_km"] / 200_000.0)
    assert got["damage"]["0.99"] == pytest.approx(
        np.quantile(doc_b["customers"]["unsprung_acceleration"], 0.99)
    )

    def refused(status: int, text: str, **params: Any) -> None:
        assert_problem(client.get(url, params=params, headers=viewer.headers), status, text)

    refused(422, "mileage_km", reference_campaign_id=far["id"])
    refused(422, "no campaign", reference_campaign_id=10**9)
    refused(422, "criterion", criterion="tyre_force")
    assert_problem(client.get(f"{API}/campaigns/{10**9}/life", headers=viewer.headers), 404)


def test_comparison_life_ratio_and_one_colour_per_campaign(
    client: StrictClient, engineer: Actor, viewer: Actor, run_inline: Callable[[int], None]
) -> None:
    a = run_campaign(client, engineer, run_inline, name="A")
    b = run_campaign(client, engineer, run_inline, region="B", name="B")
    ids = [a["id"], b["id"]]
    made = client.post(
        f"{API}/comparisons",
        json={"campaign_ids": ids, "reference_campaign_id": a["id"]},
        headers=engineer.headers,
    )
    assert made.status_code == 201, made.text
    comparison = made.json()
    tables = {t["campaign_id"]: t for t in comparison["result"]["tables"]}
    assert tables[a["id"]]["life_ratio"]["estimate"] == pytest.approx(1.0)
    ratio = tables[b["id"]]["design_ratio"]
    life = tables[b["id"]]["life_ratio"]
    assert life["estimate"] == pytest.approx(1 / ratio["estimate"])
    assert (life["low"], life["high"]) == (
        pytest.approx(1 / ratio["high"]),
        pytest.approx(1 / ratio["low"]),
    )
    assert life["low"] <= life["estimate"] <= life["high"]
    # The ratio is the design lives' ratio (the reference's is the mileage).
    assert life["estimate"] == pytest.approx(
        tables[b["id"]]["design_life_km"]["estimate"] / 200_000.0
    )

    base = f"{API}/comparisons/{comparison['id']}/plots"
    quantile = figure(client, viewer, f"{base}/quantile")
    lives = figure(client, viewer, f"{base}/life")
    for cid in ids:
        colour = plots.campaign_color(cid)
        assert tables[cid]["color"] == colour
        label = tables[cid]["label"]
        in_quantile = [t for t in quantile["data"] if t.get("legendgroup") == label]
        in_life = [t for t in lives["data"] if t.get("legendgroup") == label]
        assert len(in_quantile) == 1 and len(in_life) == 2  # curve; curve and table markers
        for trace in in_quantile + in_life:
            assert (trace.get("line", {}).get("color") or trace["marker"]["color"]) == colour
        markers = in_life[1]
        # Labelled markers: each has its quantile's text, and the legend names them.
        assert markers["text"] == ["1 %", "10 %", "50 %", "90 %", "99 %"]
        assert markers.get("showlegend", True) and "life table" in markers["name"]
    # Ticks as powers of ten, and a legend under the plot, not over its axis title.
    assert quantile["layout"]["xaxis"]["exponentformat"] == "power"
    assert lives["layout"]["yaxis"]["exponentformat"] == "power"
    for fig in (quantile, lives):
        legend = fig["layout"]["legend"]
        assert legend["yref"] == "container" and legend["y"] == 0
        assert legend["yanchor"] == "bottom"


def test_campaign_plots_explain_the_damage(
    client: StrictClient, engineer: Actor, viewer: Actor, run_inline: Callable[[int], None]
) -> None:
    cid = run_campaign(client, engineer, run_inline)["id"]
    base = f"{API}/campaigns/{cid}/plots"
    quantile = figure(client, viewer, f"{base}/quantile")
    curve, band, marker = quantile["data"]
    colour = plots.campaign_color(cid)
    assert curve["marker"]["color"] == marker["marker"]["color"] == colour
    assert band["fillcolor"].startswith("rgba(")
    title = quantile["layout"]["xaxis"]["title"]["text"]
    assert "(m/s²)^6" in title and "Σ n·Δ^β" in title
    # Hover text in the dashboard's notation, never "e+12".
    assert all("e+" not in text and "e-" not in text for text in curve["text"])
    convergence = figure(client, viewer, f"{base}/convergence")
    assert convergence["layout"]["yaxis"]["automargin"] is True
    # The long damage title is on two lines: one line was cut on the narrow plot.
    assert "<br>" in convergence["layout"]["yaxis"]["title"]["text"]
    assert convergence["data"][2]["line"]["color"] == colour
    # The criteria's bars: shades of the campaign's colour, not other campaigns' colours.
    bars = figure(client, viewer, f"{base}/contributions")["data"]
    assert [b["marker"]["line"]["color"] for b in bars] == [colour, colour]
    assert bars[0]["marker"]["color"] != bars[1]["marker"]["color"]
