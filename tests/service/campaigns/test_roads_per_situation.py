"""The read side of a campaign whose customers drive k > 1 roads per situation.

With ``roads_per_situation`` k the draws of S0 and θ are N × 15 × k in result.json, while the
damage and the speeds stay N × 15. The simulations CSV gets a row and a ``road`` column per
road, the ranking a ``roads`` list, and the road download a ``road`` parameter; a campaign
with k = 1 keeps every output as it was before the setting existed.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable
from typing import Any

import numpy as np

import roadload
from tests.service.api.conftest import Actor, StrictClient, assert_problem
from tests.service.campaigns.test_campaigns import API, results, run_campaign

K = 2
N = 2
# L = 0.5 km: each of the two roads is 250 m, at least the 200 m section the generator needs.
TWO_ROADS: dict[str, Any] = {
    "simulations_per_situation": N,
    "profile_length_km": 0.5,
    "virtual_customers": 50,
    "bootstrap_replicates": 20,
    "roads_per_situation": K,
}
ONE_ROAD_COLUMNS = ["s", "situation", "road_type", "payload", "s0_m3", "theta", "speed_kmh"]


def _two_road_campaign(
    client: StrictClient, engineer: Actor, run_inline: Callable[[int], None]
) -> tuple[dict[str, Any], dict[str, Any]]:
    campaign = run_campaign(client, engineer, run_inline, **TWO_ROADS)
    doc = results(client, engineer, campaign["id"])
    # The shapes the read side relies on (roadload._campaign.SimulationBlock).
    assert np.shape(doc["draws"]["S0"]) == (N, 15, K)
    assert np.shape(doc["draws"]["theta"]) == (N, 15, K)
    assert np.shape(doc["draws"]["speed_kmh"]) == (N, 15)
    return campaign, doc


def test_simulations_csv_has_a_row_and_a_road_column_per_road(
    client: StrictClient, engineer: Actor, run_inline: Callable[[int], None]
) -> None:
    campaign, doc = _two_road_campaign(client, engineer, run_inline)
    criteria = doc["settings"]["criteria"]
    response = client.get(
        f"{API}/campaigns/{campaign['id']}/simulations.csv", headers=engineer.headers
    )
    assert response.status_code == 200
    header, *rows = list(csv.reader(io.StringIO(response.text)))
    assert header == [
        "s",
        "situation",
        "road",
        *ONE_ROAD_COLUMNS[2:],
        *(f"damage_{c}" for c in criteria),
    ]
    # Ordered by customer, situation, then road.
    keys = [(int(r[0]), int(r[1]), int(r[2])) for r in rows]
    assert keys == [(s, j, r) for s in range(N) for j in range(15) for r in range(K)]
    draws = doc["draws"]
    for row in (dict(zip(header, values, strict=True)) for values in rows):
        s, j, r = int(row["s"]), int(row["situation"]), int(row["road"])
        assert row["road_type"] == roadload.SITUATIONS[j].road_type
        assert float(row["s0_m3"]) == draws["S0"][s][j][r]
        assert float(row["theta"]) == draws["theta"][s][j][r]
        # One speed and one damage (the sum over the roads) per situation, on each road's row.
        assert float(row["speed_kmh"]) == draws["speed_kmh"][s][j]
        for c in criteria:
            assert float(row[f"damage_{c}"]) == doc["simulations"][c][s][j]
    # The two roads of a situation are independent draws, not one road written twice.
    assert rows[0][5] != rows[1][5] and rows[0][6] != rows[1][6]


def test_ranking_gives_every_roads_draws(
    client: StrictClient, engineer: Actor, run_inline: Callable[[int], None]
) -> None:
    campaign, doc = _two_road_campaign(client, engineer, run_inline)
    criterion = "sprung_acceleration"
    damage = np.asarray(doc["simulations"][criterion])
    for order in ("severity", "index"):
        page = client.get(
            f"{API}/campaigns/{campaign['id']}/simulations",
            params={"criterion": criterion, "order": order, "limit": 100},
            headers=engineer.headers,
        )
        assert page.status_code == 200, page.text
        body = page.json()
        # One item per (s, j): the k roads of a situation make one profile of length L.
        assert body["total"] == N * 15 and len(body["items"]) == N * 15
        pairs = [(item["s"], item["situation"]) for item in body["items"]]
        if order == "index":
            assert pairs == [(s, j) for s in range(N) for j in range(15)]
        else:
            assert [item["damage"] for item in body["items"]] == sorted(
                damage.ravel(), reverse=True
            )
        for item in body["items"]:
            s, j = item["s"], item["situation"]
            assert item["damage"] == damage[s, j]
            assert item["speed_kmh"] == doc["draws"]["speed_kmh"][s][j]
            assert item["roads"] == [
                {
                    "road": r,
                    "s0_m3": doc["draws"]["S0"][s][j][r],
                    "theta": doc["draws"]["theta"][s][j][r],
                }
                for r in range(K)
            ]
            # The dashboard shows s0_m3 and θ beside a download of road 0: they are road 0's.
            assert (item["s0_m3"], item["theta"]) == (
                doc["draws"]["S0"][s][j][0],
                doc["draws"]["theta"][s][j][0],
            )


def test_road_download_names_and_regenerates_the_road(
    client: StrictClient, engineer: Actor, run_inline: Callable[[int], None]
) -> None:
    campaign, doc = _two_road_campaign(client, engineer, run_inline)
    cid, seed = campaign["id"], campaign["seed"]
    config = roadload.CampaignSettings.from_dict(campaign["settings"])
    dataset = roadload.reference_region("A")
    s, j = 1, 9
    sit = roadload.SITUATIONS[j]
    url = f"{API}/campaigns/{cid}/simulations/{s}/situations/{j}"
    heights_by_road = []
    for r in range(K):
        s0, theta, speed, profile = roadload.regenerate_road(dataset, config, seed, s, j, road=r)
        response = client.get(f"{url}/road.csv", params={"road": r}, headers=engineer.headers)
        assert response.status_code == 200
        assert response.headers["content-type"] == "text/csv; charset=utf-8"
        assert response.headers["content-disposition"] == (
            f'attachment; filename="campaign{cid}_s{s}_j{j}_r{r}_{sit.road_type}.csv"'
        )
        assert float(response.headers["x-roadload-s0-m3"]) == s0 == doc["draws"]["S0"][s][j][r]
        assert (
            float(response.headers["x-roadload-theta"]) == theta == doc["draws"]["theta"][s][j][r]
        )
        assert float(response.headers["x-roadload-speed-kmh"]) == speed
        assert speed == doc["draws"]["speed_kmh"][s][j]
        _, heights = roadload.read_profile_csv(io.StringIO(response.text))
        # The file's text is repr() of every height: read back, the very float64 values.
        np.testing.assert_array_equal(heights, profile.heights)
        # Each road is L / k long: 250 m at 0.05 m.
        assert heights.size == round(500.0 / K / config.spatial_step_m)
        heights_by_road.append(heights)
    assert not np.array_equal(heights_by_road[0], heights_by_road[1])

    # Without the parameter: road 0.
    default = client.get(f"{url}/road.csv", headers=engineer.headers)
    assert default.headers["content-disposition"].endswith(f'_r0_{sit.road_type}.csv"')
    np.testing.assert_array_equal(
        roadload.read_profile_csv(io.StringIO(default.text))[1], heights_by_road[0]
    )

    crg = client.get(f"{url}/road.crg", params={"road": 1}, headers=engineer.headers)
    assert crg.status_code == 200 and crg.headers["content-type"] == "text/plain; charset=utf-8"
    assert crg.headers["content-disposition"] == (
        f'attachment; filename="campaign{cid}_s{s}_j{j}_r1_{sit.road_type}.crg"'
    )
    # The file write_opencrg makes (its bytes are held to a golden file by
    # tests/core/test_profile_io.py) of road 1, its comment naming the road.
    s0, theta, speed, profile = roadload.regenerate_road(dataset, config, seed, s, j, road=1)
    comment = (
        f"roadload campaign {cid}, simulated customer {s}, situation {j} "
        f"({sit.road_type}, payload {sit.payload}), road 1 of 2 (250 m): S0 {s0:.6g} m3, "
        f"theta {theta:.6g}, speed {speed:.6g} km/h, seed {seed}"
    )
    whole = io.StringIO()
    roadload.write_opencrg(whole, profile.heights, profile.spatial_step_m, comment=comment)
    assert crg.content == whole.getvalue().encode()

    for fmt in ("csv", "crg"):
        problem = assert_problem(
            client.get(f"{url}/road.{fmt}", params={"road": K}, headers=engineer.headers), 404
        )
        assert "roads 0..1 per situation" in problem["detail"], problem
    assert_problem(
        client.get(f"{url}/road.csv", params={"road": -1}, headers=engineer.headers), 422
    )


def test_one_road_per_situation_keeps_the_outputs_of_before(
    client: StrictClient, engineer: Actor, run_inline: Callable[[int], None]
) -> None:
    campaign = run_campaign(client, engineer, run_inline)
    cid = campaign["id"]
    doc = results(client, engineer, cid)
    assert campaign["settings"]["roads_per_situation"] == 1
    criteria = doc["settings"]["criteria"]
    # The CSV as written before roads_per_situation existed, rebuilt here by hand.
    lines = [",".join([*ONE_ROAD_COLUMNS, *(f"damage_{c}" for c in criteria)])]
    draws = doc["draws"]
    for s in range(len(draws["S0"])):
        for j, sit in enumerate(roadload.SITUATIONS):
            values = [
                draws["S0"][s][j],
                draws["theta"][s][j],
                draws["speed_kmh"][s][j],
                *(doc["simulations"][c][s][j] for c in criteria),
            ]
            lines.append(",".join([str(s), str(j), sit.road_type, sit.payload, *map(repr, values)]))
    response = client.get(f"{API}/campaigns/{cid}/simulations.csv", headers=engineer.headers)
    assert response.text == "\n".join(lines) + "\n"

    page = client.get(
        f"{API}/campaigns/{cid}/simulations", params={"limit": 3}, headers=engineer.headers
    ).json()
    for item in page["items"]:
        assert set(item) == {
            "s",
            "situation",
            "road_type",
            "payload",
            "s0_m3",
            "theta",
            "speed_kmh",
            "damage",
        }

    url = f"{API}/campaigns/{cid}/simulations/0/situations/3"
    implicit = client.get(f"{url}/road.crg", headers=engineer.headers)
    explicit = client.get(f"{url}/road.crg", params={"road": 0}, headers=engineer.headers)
    assert implicit.status_code == explicit.status_code == 200
    assert explicit.content == implicit.content
    assert implicit.headers["content-disposition"] == (
        f'attachment; filename="campaign{cid}_s0_j3_country.crg"'
    )
    comment = implicit.text.split("\n")[1]  # the line after $CT
    assert comment.startswith(f"roadload campaign {cid}, simulated customer 0, situation 3 ")
    assert "road" not in comment.replace("roadload", "")
    problem = assert_problem(
        client.get(f"{url}/road.csv", params={"road": 1}, headers=engineer.headers), 404
    )
    assert "roads 0..0 per situation" in problem["detail"]
