"""Campaign routes: create, run (inline), results, cancel, delete, variants, drill-down, SSE."""

from __future__ import annotations

import csv
import io
import json
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from sqlalchemy import Engine, event

import roadload
from roadload_service.campaigns import flows
from roadload_service.campaigns.schemas import CAMPAIGN_SETTING_NAMES
from roadload_service.campaigns.status import population_weight
from roadload_service.settings import Settings
from tests.service.api.conftest import Actor, StrictClient, assert_problem
from tests.service.campaigns.conftest import SMALL

API = "/api/v1"


def create(client: StrictClient, actor: Actor, status: int = 202, **body: Any) -> dict[str, Any]:
    payload = {"region": "A", "seed": 7, "chunk_size": 2, **SMALL, **body}
    response = client.post(f"{API}/campaigns", json=payload, headers=actor.headers)
    assert response.status_code == status, response.text
    out: dict[str, Any] = response.json()
    if status == 202:
        assert response.headers["location"] == f"{API}/campaigns/{out['id']}"
    return out


def run_campaign(
    client: StrictClient, actor: Actor, run_inline: Callable[[int], None], **body: Any
) -> dict[str, Any]:
    campaign = create(client, actor, **body)
    run_inline(campaign["id"])
    got = client.get(f"{API}/campaigns/{campaign['id']}", headers=actor.headers).json()
    assert got["status"] == "succeeded", got
    return got


def results(client: StrictClient, actor: Actor, campaign_id: int) -> dict[str, Any]:
    response = client.get(f"{API}/campaigns/{campaign_id}/results", headers=actor.headers)
    assert response.status_code == 200, response.text
    doc: dict[str, Any] = response.json()
    return doc


def test_create_run_and_results_equal_the_library(
    client: StrictClient, engineer: Actor, run_inline: Callable[[int], None]
) -> None:
    campaign = create(client, engineer, name="A small")
    assert campaign["status"] == "queued"
    assert campaign["seed"] == 7 and campaign["region"] == "A"
    assert campaign["settings"]["simulations_per_situation"] == 4
    assert campaign["settings"]["virtual_customers"] == 200
    assert campaign["chunks_total"] == 2 and campaign["progress"] == 0.0
    cid = campaign["id"]
    for path in ("results", "results.csv", "simulations.csv", "plots/quantile", "simulations"):
        assert_problem(
            client.get(f"{API}/campaigns/{cid}/{path}", headers=engineer.headers), 409, "result"
        )

    run_inline(cid)
    done = client.get(f"{API}/campaigns/{cid}", headers=engineer.headers).json()
    assert done["status"] == "succeeded" and done["progress"] == 1.0
    assert done["finished_at"] is not None and done["error"] is None

    doc = results(client, engineer, cid)
    settings = roadload.CampaignSettings.from_dict(
        {k: v for k, v in SMALL.items() if k in CAMPAIGN_SETTING_NAMES}
    )
    expected = roadload.run_campaign(
        roadload.reference_region("A"), roadload.DEFAULT_VEHICLE, settings, 7
    ).to_dict()
    assert doc["kind"] == "roadload.campaign_result" and doc["seed"] == 7
    assert doc["settings"] == expected["settings"]
    for key in ("simulations", "customers", "draws"):
        for name, values in expected[key].items():
            np.testing.assert_array_equal(np.asarray(doc[key][name]), np.asarray(values))
    assert doc["quantiles"] == expected["quantiles"]
    assert doc["customer_simulation"] == expected["customer_simulation"]
    # The library reads the document back: it is the CLI's format.
    roadload.CampaignResult.from_dict(doc)


def test_the_spectra_sidecar_downloads_beside_result_json_and_loads(
    client: StrictClient, engineer: Actor, run_inline: Callable[[int], None], tmp_path: Any
) -> None:
    cid = run_campaign(client, engineer, run_inline)["id"]
    base = f"{API}/campaigns/{cid}"
    doc = client.get(f"{base}/results", headers=engineer.headers)
    blob = client.get(f"{base}/result.json.spectra.bin", headers=engineer.headers)
    assert blob.status_code == 200
    assert blob.headers["content-type"] == "application/octet-stream"
    assert doc.json()["spectra"]["bytes"] == len(blob.content)
    (tmp_path / "result.json").write_bytes(doc.content)
    alone = roadload.CampaignResult.load(tmp_path / "result.json")
    assert not alone.has_spectra  # readable without them, saying why
    (tmp_path / "result.json.spectra.bin").write_bytes(blob.content)
    again = roadload.CampaignResult.load(tmp_path / "result.json", verify=True)
    settings = roadload.CampaignSettings.from_dict(
        {k: v for k, v in SMALL.items() if k in CAMPAIGN_SETTING_NAMES}
    )
    expected = roadload.run_campaign(
        roadload.reference_region("A"), roadload.DEFAULT_VEHICLE, settings, 7
    )
    for c in settings.criteria:
        # The chunks' spectra merged by the service are the library's, bit for bit.
        np.testing.assert_array_equal(again.profile_spectra(c), expected.profile_spectra(c))
    # A campaign without spectra (an earlier release's) has no such file: 404 saying why.
    assert_problem(
        client.get(f"{API}/campaigns/999999/result.json.spectra.bin", headers=engineer.headers),
        404,
    )


def test_quantile_customers_spectra_plot_and_csv(
    client: StrictClient, engineer: Actor, run_inline: Callable[[int], None]
) -> None:
    cid = run_campaign(client, engineer, run_inline)["id"]
    doc = results(client, engineer, cid)
    criterion = doc["settings"]["criteria"][1]
    fig = client.get(
        f"{API}/campaigns/{cid}/plots/spectra",
        params={"criterion": criterion},
        headers=engineer.headers,
    ).json()
    traces = fig["data"]
    assert [t["name"].split(" customer")[0] for t in traces] == ["50 %", "90 %", "99 %"]
    assert fig["layout"]["xaxis"]["type"] == "log" and fig["layout"]["yaxis"]["type"] == "log"
    assert len({t["line"]["color"] for t in traces}) == 1  # the campaign's one colour
    for t in traces:
        y = np.asarray(t["y"])
        assert np.all(y > 0) and np.all(np.diff(y) <= 0)  # cumulative from the top
    # The customers are the nearest-rank quantiles of /results' damages, found here anew.
    damage = np.asarray(doc["customers"][criterion])
    order = np.argsort(damage, kind="stable")
    m = damage.size
    expect = [int(order[max(int(np.ceil(q * m - 1e-9)), 1) - 1]) for q in (0.5, 0.9, 0.99)]
    assert [int(t["name"].split("#")[1].rstrip(")")) for t in traces] == expect

    response = client.get(f"{API}/campaigns/{cid}/spectra.csv", headers=engineer.headers)
    assert response.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(response.text)))
    assert {r["criterion"] for r in rows} == set(doc["settings"]["criteria"])
    mine = [r for r in rows if r["criterion"] == criterion and r["quantile"] == "0.99"]
    assert {int(r["customer"]) for r in mine} == {expect[2]}
    cycles = np.array([float(r["cycles"]) for r in mine])
    above = np.array([float(r["cycles_at_or_above"]) for r in mine])
    np.testing.assert_allclose(above, np.cumsum(cycles[::-1])[::-1], rtol=1e-12)
    # Σ n·Δ^β over the bins at their geometric centres is the customer's damage to within
    # the centre-binning bias (docs/spectra.md: a few % at 25 bins a decade and β = 6).
    low = np.array([float(r["range_low"]) for r in mine])[1:-1]
    high = np.array([float(r["range_high"]) for r in mine])[1:-1]
    beta = doc["settings"]["basquin_beta"]
    centred = float(np.sum(cycles[1:-1] * np.sqrt(low * high) ** beta))
    assert centred == pytest.approx(damage[expect[2]], rel=0.05)


def test_csv_downloads(
    client: StrictClient, engineer: Actor, run_inline: Callable[[int], None]
) -> None:
    cid = run_campaign(client, engineer, run_inline)["id"]
    doc = results(client, engineer, cid)
    response = client.get(f"{API}/campaigns/{cid}/results.csv", headers=engineer.headers)
    assert response.headers["content-type"].startswith("text/csv")
    assert "attachment" in response.headers["content-disposition"]
    rows = list(csv.DictReader(io.StringIO(response.text)))
    assert len(rows) == 200
    assert [int(r["simulated_customer"]) for r in rows] == doc["customer_simulation"]
    for criterion in doc["settings"]["criteria"]:
        got = [float(r[f"damage_{criterion}"]) for r in rows]
        assert got == doc["customers"][criterion]

    response = client.get(f"{API}/campaigns/{cid}/simulations.csv", headers=engineer.headers)
    rows = list(csv.DictReader(io.StringIO(response.text)))
    assert len(rows) == 4 * 15
    last = rows[-1]
    assert (int(last["s"]), int(last["situation"]), last["road_type"]) == (3, 14, "off_road")
    assert float(last["s0_m3"]) == doc["draws"]["S0"][3][14]
    assert (
        float(last["damage_sprung_acceleration"])
        == doc["simulations"]["sprung_acceleration"][3][14]
    )


def test_invalid_requests_are_422_with_the_library_message(
    client: StrictClient, engineer: Actor, viewer: Actor
) -> None:
    body = assert_problem(
        client.post(
            f"{API}/campaigns",
            json={"region": "A", "simulations_per_situation": 0},
            headers=engineer.headers,
        ),
        422,
        "simulations_per_situation must be a whole number >= 1",
    )
    assert body["title"]
    assert_problem(
        client.post(f"{API}/campaigns", json={"region": "A", "beta": 3}, headers=engineer.headers),
        422,
        "beta",
    )
    assert_problem(
        client.post(
            f"{API}/campaigns",
            json={"region": "A", "band_per_m": [1, 20]},
            headers=engineer.headers,
        ),
        422,
        "band_per_m",
    )
    assert_problem(
        client.post(
            f"{API}/campaigns",
            json={"region": "A", "vehicle_overrides": {"tyre_stiffness_factor": -1}},
            headers=engineer.headers,
        ),
        422,
        "tyre_stiffness_factor",
    )
    assert_problem(
        client.post(
            f"{API}/campaigns",
            json={"region": "A", "vehicle_overrides": {"wheels": 3}},
            headers=engineer.headers,
        ),
        422,
        "wheels",
    )
    assert_problem(
        client.post(f"{API}/campaigns", json={"region": "Atlantis"}, headers=engineer.headers),
        422,
        "Atlantis",
    )
    assert_problem(
        client.post(
            f"{API}/campaigns", json={"dataset_version_id": 10**9}, headers=engineer.headers
        ),
        422,
        "dataset version",
    )
    assert_problem(
        client.post(
            f"{API}/campaigns", json={"region": "A", "vehicle_id": 10**9}, headers=engineer.headers
        ),
        422,
        "vehicle",
    )
    assert_problem(
        client.post(f"{API}/campaigns", json={"region": "A", "seed": -1}, headers=engineer.headers),
        422,
        "seed",
    )
    assert_problem(
        client.post(f"{API}/campaigns", json={"region": "A"}, headers=viewer.headers), 403
    )
    assert_problem(client.post(f"{API}/campaigns", json={"region": "A"}), 401)
    assert_problem(client.get(f"{API}/campaigns/{10**9}", headers=viewer.headers), 404)


def test_idempotent_create(client: StrictClient, engineer: Actor) -> None:
    headers = engineer.headers | {"Idempotency-Key": f"k-{engineer.id}"}
    body = {"region": "A", "seed": 3, **SMALL}
    first = client.post(f"{API}/campaigns", json=body, headers=headers)
    again = client.post(f"{API}/campaigns", json=body, headers=headers)
    assert first.status_code == again.status_code == 202
    assert first.json()["id"] == again.json()["id"]
    assert again.headers["location"] == first.headers["location"]


def test_list_and_filters(
    client: StrictClient, engineer: Actor, other_engineer: Actor, viewer: Actor
) -> None:
    mine = create(client, engineer, region="B")
    theirs = create(client, other_engineer)
    page = client.get(
        f"{API}/campaigns", params={"owner": engineer.id}, headers=viewer.headers
    ).json()
    assert [c["id"] for c in page["items"]] == [mine["id"]] and page["total"] == 1
    page = client.get(
        f"{API}/campaigns",
        params={"owner": other_engineer.id, "region": "A", "status": "queued"},
        headers=viewer.headers,
    ).json()
    assert [c["id"] for c in page["items"]] == [theirs["id"]]
    page = client.get(
        f"{API}/campaigns",
        params={"owner": engineer.id, "region": "A"},
        headers=viewer.headers,
    ).json()
    assert page["items"] == []
    page = client.get(
        f"{API}/campaigns", params={"limit": 1, "offset": 0}, headers=viewer.headers
    ).json()
    assert len(page["items"]) == 1 and page["total"] >= 2 and page["limit"] == 1
    assert_problem(
        client.get(f"{API}/campaigns", params={"status": "done"}, headers=viewer.headers), 422
    )


def test_list_items_equal_single_reads_in_a_bounded_number_of_queries(
    app: FastAPI,
    client: StrictClient,
    engine: Engine,
    settings: Settings,
    engineer: Actor,
    viewer: Actor,
    run_inline: Callable[[int], None],
) -> None:
    factory = app.state.sessionmaker
    done = run_campaign(client, engineer, run_inline)
    # One of its two chunks stored: half the simulations, none of the population stage yet.
    partial = create(client, engineer)
    flows.run_chunk(factory, settings, partial["id"], 0)
    queued = [create(client, engineer) for _ in range(3)]
    ids = [c["id"] for c in (*reversed(queued), partial, done)]

    statements: list[str] = []

    def count(*args: Any) -> None:
        statements.append(str(args[2]))

    def listing(limit: int) -> list[dict[str, Any]]:
        statements.clear()
        event.listen(engine, "before_cursor_execute", count)
        try:
            page = client.get(
                f"{API}/campaigns",
                params={"owner": engineer.id, "limit": limit},
                headers=viewer.headers,
            ).json()
        finally:
            event.remove(engine, "before_cursor_execute", count)
        items: list[dict[str, Any]] = page["items"]
        return items

    items = listing(50)
    many = len(statements)
    assert [c["id"] for c in items][: len(ids)] == ids
    for item in items[: len(ids)]:
        single = client.get(f"{API}/campaigns/{item['id']}", headers=viewer.headers).json()
        assert item == {**single, "eta_s": item["eta_s"]}
    by_id = {c["id"]: c for c in items}
    half = (1.0 - population_weight(partial["settings"])) * 0.5
    assert by_id[partial["id"]]["progress"] == pytest.approx(half)
    assert by_id[done["id"]]["progress"] == 1.0
    # The page costs the same few queries for 1 campaign as for 5 (plus authentication).
    listing(1)
    assert many == len(statements) <= 10, statements


def test_cancel_delete_and_ownership(
    client: StrictClient,
    engineer: Actor,
    other_engineer: Actor,
    admin: Actor,
    run_inline: Callable[[int], None],
) -> None:
    queued = create(client, engineer)
    url = f"{API}/campaigns/{queued['id']}"
    assert_problem(client.post(f"{url}/cancel", headers=other_engineer.headers), 403, "owner")
    assert_problem(client.delete(url, headers=engineer.headers), 409, "queued")
    cancelled = client.post(f"{url}/cancel", headers=admin.headers)
    assert cancelled.status_code == 200
    assert cancelled.json()["status"] == "cancelled"
    assert_problem(client.post(f"{url}/cancel", headers=engineer.headers), 409, "cancelled")
    assert_problem(client.get(f"{url}/results", headers=engineer.headers), 409)

    own = create(client, engineer)
    assert (
        client.post(f"{API}/campaigns/{own['id']}/cancel", headers=engineer.headers).json()[
            "status"
        ]
        == "cancelled"
    )

    finished = run_campaign(client, engineer, run_inline)
    furl = f"{API}/campaigns/{finished['id']}"
    assert_problem(client.post(f"{furl}/cancel", headers=engineer.headers), 409, "succeeded")
    assert_problem(client.delete(furl, headers=other_engineer.headers), 403)
    assert client.delete(furl, headers=engineer.headers).status_code == 204
    assert_problem(client.get(furl, headers=engineer.headers), 404)
    assert_problem(client.get(f"{furl}/results", headers=engineer.headers), 404)
    assert client.delete(url, headers=admin.headers).status_code == 204
    assert_problem(client.delete(url, headers=admin.headers), 404)


def test_variant_shares_seed_and_draws(
    client: StrictClient, engineer: Actor, run_inline: Callable[[int], None]
) -> None:
    parent = run_campaign(client, engineer, run_inline)
    response = client.post(
        f"{API}/campaigns/{parent['id']}/variants",
        json={"vehicle_overrides": {"tyre_stiffness_factor": 1.25}, "name": "kt x1.25"},
        headers=engineer.headers,
    )
    assert response.status_code == 202, response.text
    variant = response.json()
    assert response.headers["location"] == f"{API}/campaigns/{variant['id']}"
    assert variant["parent_id"] == parent["id"] and variant["seed"] == parent["seed"]
    assert variant["settings"] == parent["settings"]
    assert variant["dataset_version_id"] == parent["dataset_version_id"]
    assert variant["vehicle"]["tyre_stiffness_n_per_m"] == pytest.approx(
        1.25 * parent["vehicle"]["tyre_stiffness_n_per_m"]
    )
    run_inline(variant["id"])
    a, b = results(client, engineer, parent["id"]), results(client, engineer, variant["id"])
    assert a["draws"] == b["draws"]
    assert a["customer_simulation"] == b["customer_simulation"]
    assert a["simulations"]["sprung_acceleration"] != b["simulations"]["sprung_acceleration"]
    assert_problem(
        client.post(f"{API}/campaigns/{10**9}/variants", json={}, headers=engineer.headers),
        404,
    )
    assert_problem(
        client.post(
            f"{API}/campaigns/{parent['id']}/variants",
            json={"vehicle_overrides": {"tyre_stiffness_factor": 0}},
            headers=engineer.headers,
        ),
        422,
        "tyre_stiffness_factor",
    )


def test_variant_does_not_apply_the_parents_vehicle_factors_twice(
    client: StrictClient, engineer: Actor
) -> None:
    # The parent's snapshot is its effective vehicle, factors included: a variant built on it
    # keeps those values and sets its own factor settings to 1.
    parent = create(client, engineer, tyre_stiffness_factor=1.25, sprung_mass_factor=0.9)
    base = create(client, engineer)
    assert parent["vehicle"]["tyre_stiffness_n_per_m"] == pytest.approx(
        1.25 * base["vehicle"]["tyre_stiffness_n_per_m"], rel=1e-15
    )
    same = client.post(
        f"{API}/campaigns/{parent['id']}/variants", json={}, headers=engineer.headers
    ).json()
    assert same["vehicle"] == parent["vehicle"]
    assert same["settings"]["tyre_stiffness_factor"] == 1.0
    assert same["settings"]["sprung_mass_factor"] == 1.0
    stiffer = client.post(
        f"{API}/campaigns/{parent['id']}/variants",
        json={"vehicle_overrides": {"tyre_stiffness_factor": 1.25}},
        headers=engineer.headers,
    ).json()
    assert stiffer["vehicle"]["tyre_stiffness_n_per_m"] == pytest.approx(
        1.25 * parent["vehicle"]["tyre_stiffness_n_per_m"], rel=1e-15
    )


def test_drill_down_regenerates_the_simulated_road(
    client: StrictClient, engineer: Actor, run_inline: Callable[[int], None]
) -> None:
    cid = run_campaign(client, engineer, run_inline)["id"]
    doc = results(client, engineer, cid)
    damage = np.asarray(doc["simulations"]["unsprung_acceleration"])
    page = client.get(
        f"{API}/campaigns/{cid}/simulations",
        params={"order": "severity", "criterion": "unsprung_acceleration", "limit": 5},
        headers=engineer.headers,
    ).json()
    assert page["total"] == 60 and len(page["items"]) == 5
    values = [item["damage"] for item in page["items"]]
    assert values == sorted(damage.ravel(), reverse=True)[:5]
    top = page["items"][0]
    s, j = top["s"], top["situation"]
    assert damage[s, j] == damage.max()
    assert top["s0_m3"] == doc["draws"]["S0"][s][j]
    assert top["theta"] == doc["draws"]["theta"][s][j]
    assert top["speed_kmh"] == doc["draws"]["speed_kmh"][s][j]
    assert top["road_type"] == doc["situations"][j]["road_type"]

    url = f"{API}/campaigns/{cid}/simulations/{s}/situations/{j}"
    response = client.get(f"{url}/road.csv", headers=engineer.headers)
    assert response.status_code == 200
    assert "attachment" in response.headers["content-disposition"]
    assert float(response.headers["x-roadload-s0-m3"]) == doc["draws"]["S0"][s][j]
    assert float(response.headers["x-roadload-theta"]) == doc["draws"]["theta"][s][j]
    assert float(response.headers["x-roadload-speed-kmh"]) == doc["draws"]["speed_kmh"][s][j]
    distance, heights = roadload.read_profile_csv(io.StringIO(response.text))
    settings = doc["settings"]
    assert heights.size == round(settings["profile_length_km"] * 1000 / settings["spatial_step_m"])
    assert distance[1] - distance[0] == pytest.approx(settings["spatial_step_m"])
    # The very profile the campaign drove: regenerated in-process from the same inputs.
    config = roadload.CampaignSettings.from_dict(settings)
    s0, theta, speed, profile = roadload.regenerate_road(
        roadload.reference_region("A"), config, 7, s, j
    )
    np.testing.assert_array_equal(heights, profile.heights)
    assert (s0, theta, speed) == (
        doc["draws"]["S0"][s][j],
        doc["draws"]["theta"][s][j],
        doc["draws"]["speed_kmh"][s][j],
    )

    crg = client.get(f"{url}/road.crg", headers=engineer.headers)
    assert crg.status_code == 200 and crg.headers["content-disposition"].endswith('.crg"')
    _, crg_heights = roadload.read_opencrg(io.StringIO(crg.text))
    np.testing.assert_allclose(crg_heights, heights, rtol=0, atol=1e-6)

    assert_problem(
        client.get(
            f"{API}/campaigns/{cid}/simulations/4/situations/0/road.csv", headers=engineer.headers
        ),
        404,
    )
    assert_problem(
        client.get(
            f"{API}/campaigns/{cid}/simulations/0/situations/15/road.crg", headers=engineer.headers
        ),
        404,
    )
    assert_problem(
        client.get(
            f"{API}/campaigns/{cid}/simulations",
            params={"criterion": "suspension_travel"},
            headers=engineer.headers,
        ),
        422,
        "criterion",
    )
    assert_problem(
        client.get(
            f"{API}/campaigns/{cid}/simulations",
            params={"order": "random"},
            headers=engineer.headers,
        ),
        422,
        "order",
    )


def _events(text: str) -> list[tuple[str, dict[str, Any]]]:
    events = []
    for block in text.strip().split("\n\n"):
        fields = dict(
            line.split(": ", 1) for line in block.splitlines() if not line.startswith(":")
        )
        if "event" in fields:
            events.append((fields["event"], json.loads(fields["data"])))
    return events


def test_event_stream(
    client: StrictClient, engineer: Actor, viewer: Actor, run_inline: Callable[[int], None]
) -> None:
    done = run_campaign(client, engineer, run_inline)
    with client.stream(
        "GET", f"{API}/campaigns/{done['id']}/events", headers=viewer.headers
    ) as response:
        assert response.status_code == 200
        assert response.headers["content-type"].startswith("text/event-stream")
        text = "".join(response.iter_text())
    events = _events(text)
    assert [e for e, _ in events] == ["status", "end"]
    assert events[0][1]["status"] == "succeeded" and events[0][1]["progress"] == 1.0

    queued = create(client, engineer)
    with client.stream(
        "GET",
        f"{API}/campaigns/{queued['id']}/events",
        params={"max_seconds": 1.2},
        headers=viewer.headers,
    ) as response:
        text = "".join(response.iter_text())
    events = _events(text)
    assert events[0] == ("status", events[0][1]) and events[0][1]["status"] == "queued"
    assert events[-1][0] == "timeout"
    assert_problem(client.get(f"{API}/campaigns/{10**9}/events", headers=viewer.headers), 404)
    assert_problem(
        client.get(
            f"{API}/campaigns/{queued['id']}/events",
            params={"max_seconds": 0},
            headers=viewer.headers,
        ),
        422,
    )


def test_event_stream_follows_a_running_campaign(
    client: StrictClient, engineer: Actor, run_inline: Callable[[int], None]
) -> None:
    campaign = create(client, engineer, chunk_size=1)
    # The "worker": the chunks run in another thread while the stream is read.
    worker = threading.Thread(target=lambda: (time.sleep(0.3), run_inline(campaign["id"])))
    worker.start()
    try:
        with client.stream(
            "GET",
            f"{API}/campaigns/{campaign['id']}/events",
            params={"max_seconds": 60},
            headers=engineer.headers,
        ) as response:
            text = "".join(response.iter_text())
    finally:
        worker.join()
    events = _events(text)
    names = [e for e, _ in events]
    statuses = [d["status"] for e, d in events if e == "status"]
    assert statuses[0] == "queued" and statuses[-1] == "succeeded", events
    assert names[-1] == "end" and events[-1][1]["progress"] == 1.0
    progress = [d["progress"] for _, d in events]
    assert progress == sorted(progress)
