"""Plot endpoints (real traces, checked against the result) and comparisons (life tables)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import plotly.graph_objects as go
import pytest
from scipy.special import ndtri

from tests.service.api.conftest import Actor, StrictClient, assert_problem
from tests.service.campaigns.test_campaigns import API, create, results, run_campaign


def figure(client: StrictClient, actor: Actor, url: str, **params: Any) -> dict[str, Any]:
    response = client.get(url, params=params, headers=actor.headers)
    assert response.status_code == 200, response.text
    fig: dict[str, Any] = response.json()
    assert set(fig) == {"data", "layout"}
    go.Figure(fig)  # plotly validates every trace and layout property (raises on a bad one)
    assert fig["data"], "a figure without traces"
    for trace in fig["data"]:
        assert len(trace["x"]) == len(trace["y"]) > 0
    return fig


def test_campaign_plots(
    client: StrictClient, viewer: Actor, engineer: Actor, run_inline: Callable[[int], None]
) -> None:
    cid = run_campaign(client, engineer, run_inline)["id"]
    doc = results(client, engineer, cid)
    base = f"{API}/campaigns/{cid}/plots"

    fig = figure(client, viewer, f"{base}/quantile", criterion="unsprung_acceleration")
    curve, band, marker = fig["data"]
    damage = np.sort(doc["customers"]["unsprung_acceleration"])
    assert curve["x"] == list(damage) and len(curve["y"]) == 200
    assert np.all(np.diff(curve["y"]) > 0)
    assert curve["y"][0] == pytest.approx(ndtri(0.5 / 200))
    assert curve["y"][-1] == pytest.approx(ndtri(1 - 0.5 / 200))
    interval = doc["design_quantile_interval"]["unsprung_acceleration"]
    assert marker["x"] == [interval["estimate"]]
    assert marker["y"] == [pytest.approx(ndtri(0.99))]
    assert min(band["x"]) == interval["low"] and max(band["x"]) == interval["high"]
    layout = fig["layout"]
    assert layout["xaxis"]["type"] == "log"
    assert (
        layout["yaxis"]["ticktext"][0] == "0.0001" and layout["yaxis"]["ticktext"][-1] == "0.9999"
    )
    assert layout["yaxis"]["tickvals"][0] == pytest.approx(ndtri(1e-4))
    # Default criterion: the first one.
    default = figure(client, viewer, f"{base}/quantile")
    assert default["data"][0]["x"] == list(np.sort(doc["customers"]["sprung_acceleration"]))

    fig = figure(client, viewer, f"{base}/contributions")
    assert [t["name"] for t in fig["data"]] == doc["settings"]["criteria"]
    for trace in fig["data"]:
        assert len(trace["x"]) == 15 and sum(trace["y"]) == pytest.approx(100.0)
        assert trace["y"][0] == pytest.approx(100 * doc["contributions"][trace["name"]]["city:0%"])
    one = figure(client, viewer, f"{base}/contributions", criterion="unsprung_acceleration")
    assert [t["name"] for t in one["data"]] == ["unsprung_acceleration"]

    fig = figure(client, viewer, f"{base}/convergence")
    rows = doc["convergence"]["sprung_acceleration"]
    low, high, estimate = fig["data"]
    assert estimate["x"] == [r["n"] for r in rows]
    assert estimate["y"] == [r["estimate"] for r in rows]
    assert low["y"] == [r["low"] for r in rows] and high["y"] == [r["high"] for r in rows]
    assert estimate["y"][-1] == doc["quantiles"]["sprung_acceleration"]["0.99"]

    for path in ("quantile", "convergence", "contributions"):
        assert_problem(
            client.get(
                f"{base}/{path}", params={"criterion": "suspension_travel"}, headers=viewer.headers
            ),
            422,
            "criterion",
        )
    assert_problem(
        client.get(f"{API}/campaigns/{10**9}/plots/quantile", headers=viewer.headers), 404
    )


def test_comparison_of_regions_and_a_stiffer_tyre(
    client: StrictClient, engineer: Actor, viewer: Actor, run_inline: Callable[[int], None]
) -> None:
    a = run_campaign(client, engineer, run_inline, name="A")
    b = run_campaign(client, engineer, run_inline, region="B", name="B")
    variant = client.post(
        f"{API}/campaigns/{a['id']}/variants",
        json={"vehicle_overrides": {"tyre_stiffness_factor": 1.25}, "name": "A kt x1.25"},
        headers=engineer.headers,
    ).json()
    run_inline(variant["id"])
    ids = [a["id"], b["id"], variant["id"]]
    response = client.post(
        f"{API}/comparisons",
        json={
            "campaign_ids": ids,
            "reference_campaign_id": a["id"],
            "design_quantile": 0.99,
            "criterion": "sprung_acceleration",
        },
        headers=engineer.headers,
    )
    assert response.status_code == 201, response.text
    comparison = response.json()
    assert response.headers["location"] == f"{API}/comparisons/{comparison['id']}"
    assert comparison["campaign_ids"] == ids and comparison["reference_campaign_id"] == a["id"]
    tables = {t["campaign_id"]: t for t in comparison["result"]["tables"]}
    assert list(tables) == ids
    life = {cid: t["life_km"] for cid, t in tables.items()}
    # The reference's design customer lives exactly the target mileage.
    assert life[a["id"]]["0.99"] == pytest.approx(200_000.0)
    for q in ("0.5", "0.9", "0.99"):
        assert life[b["id"]][q] < life[a["id"]][q], q
        assert life[variant["id"]][q] < life[a["id"]][q], q
    assert tables[variant["id"]]["paired"] is True
    assert tables[a["id"]]["label"] == f"#{a['id']} A"

    got = client.get(f"{API}/comparisons/{comparison['id']}", headers=viewer.headers).json()
    assert got == comparison
    listed = client.get(
        f"{API}/comparisons", params={"owner": engineer.id}, headers=viewer.headers
    ).json()
    assert [c["id"] for c in listed["items"]] == [comparison["id"]] and listed["total"] == 1

    base = f"{API}/comparisons/{comparison['id']}/plots"
    overlay = figure(client, viewer, f"{base}/quantile")
    assert len(overlay["data"]) == 3
    for trace, cid in zip(overlay["data"], ids, strict=True):
        doc = results(client, engineer, cid)
        assert trace["x"] == list(np.sort(doc["customers"]["sprung_acceleration"]))

    fig = figure(client, viewer, f"{base}/life")
    assert fig["layout"]["yaxis"]["type"] == "log"
    curves = fig["data"][0:6:2]
    markers = fig["data"][1:6:2]
    target = fig["data"][6]
    assert len(fig["data"]) == 7
    assert target["y"] == [200_000.0, 200_000.0] and target["x"] == [0.0, 100.0]
    for curve, mark, cid in zip(curves, markers, ids, strict=True):
        assert len(curve["x"]) == 200
        assert curve["x"][0] == 0.0 and curve["x"][-1] == 100.0
        assert np.all(np.diff(curve["y"]) <= 0)  # more severe customers, shorter lives
        assert mark["x"] == pytest.approx([1.0, 10.0, 50.0, 90.0, 99.0])
        assert mark["y"] == [life[cid][k] for k in ("0.01", "0.1", "0.5", "0.9", "0.99")]
        # The curve's ends are the population's extremes.
        doc = results(client, engineer, cid)
        damage = np.asarray(doc["customers"]["sprung_acceleration"])
        target_damage = comparison["result"]["target_damage"]
        assert curve["y"][-1] == pytest.approx(target_damage / damage.max() * 200_000.0)

    # The reference is added when left out of the list, and leads the tables.
    response = client.post(
        f"{API}/comparisons",
        json={"campaign_ids": [b["id"]], "reference_campaign_id": a["id"]},
        headers=engineer.headers,
    )
    assert response.status_code == 201
    assert response.json()["campaign_ids"] == [a["id"], b["id"]]

    # Deleted by its owner (a viewer may not); the campaigns stay.
    url = f"{API}/comparisons/{response.json()['id']}"
    assert_problem(client.delete(url, headers=viewer.headers), 403)
    assert client.delete(url, headers=engineer.headers).status_code == 204
    assert_problem(client.get(url, headers=viewer.headers), 404, "no comparison")
    assert_problem(client.delete(url, headers=engineer.headers), 404, "no comparison")
    assert client.get(f"{API}/campaigns/{b['id']}", headers=viewer.headers).status_code == 200


def test_comparison_refusals(
    client: StrictClient, engineer: Actor, viewer: Actor, run_inline: Callable[[int], None]
) -> None:
    a = run_campaign(client, engineer, run_inline)
    other_mileage = run_campaign(client, engineer, run_inline, mileage_km=100_000)
    queued = create(client, engineer)

    def post(body: dict[str, Any], actor: Actor = engineer) -> Any:
        return client.post(f"{API}/comparisons", json=body, headers=actor.headers)

    assert_problem(
        post({"campaign_ids": [a["id"], other_mileage["id"]], "reference_campaign_id": a["id"]}),
        422,
        "mileage_km",
    )
    assert_problem(
        post({"campaign_ids": [a["id"], queued["id"]], "reference_campaign_id": a["id"]}),
        409,
        "queued",
    )
    assert_problem(
        post({"campaign_ids": [a["id"], 10**9], "reference_campaign_id": a["id"]}),
        422,
        "no campaign",
    )
    assert_problem(
        post(
            {
                "campaign_ids": [a["id"]],
                "reference_campaign_id": a["id"],
                "criterion": "suspension_travel",
            }
        ),
        422,
        "suspension_travel",
    )
    assert_problem(
        post({"campaign_ids": [a["id"]], "reference_campaign_id": a["id"], "design_quantile": 1}),
        422,
    )
    assert_problem(post({"campaign_ids": [], "reference_campaign_id": a["id"]}), 422)
    assert_problem(post({"campaign_ids": [a["id"]], "reference_campaign_id": a["id"]}, viewer), 403)
    assert_problem(client.get(f"{API}/comparisons/{10**9}", headers=viewer.headers), 404)
    assert_problem(client.get(f"{API}/comparisons/{10**9}/plots/life", headers=viewer.headers), 404)

    # A compared campaign deleted later: the tables stay, its curve cannot be drawn.
    b = run_campaign(client, engineer, run_inline)
    made = post({"campaign_ids": [a["id"], b["id"]], "reference_campaign_id": a["id"]}).json()
    assert client.delete(f"{API}/campaigns/{b['id']}", headers=engineer.headers).status_code == 204
    kept = client.get(f"{API}/comparisons/{made['id']}", headers=viewer.headers).json()
    assert len(kept["result"]["tables"]) == 2
    assert_problem(
        client.get(f"{API}/comparisons/{made['id']}/plots/life", headers=viewer.headers),
        409,
        "deleted",
    )
    # Deleting the reference deletes its comparisons.
    assert client.delete(f"{API}/campaigns/{a['id']}", headers=engineer.headers).status_code == 204
    assert_problem(client.get(f"{API}/comparisons/{made['id']}", headers=viewer.headers), 404)
