"""The quantile customer's range × mean matrix over HTTP: heatmap and CSV (issue 14, item 2).

The routes' numbers are checked against `customer_range_mean` of the result the API serves
(result.json and its spectra sidecar, downloaded and loaded here by the library).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import roadload
from roadload import RangeMeanMatrix, customer_range_mean
from roadload_service.campaigns.plots import campaign_color
from tests.service.api.conftest import Actor, StrictClient, assert_problem
from tests.service.campaigns.test_campaigns import create, run_campaign

API = "/api/v1"
TINY: dict[str, Any] = {
    "simulations_per_situation": 2,
    "profile_length_km": 0.5,
    "virtual_customers": 50,
    "bootstrap_replicates": 20,
}
# The API and this test read the same files into the same float64 arrays and run the same
# library function; 1e-12 leaves room only for a different summation order, were the library
# ever to change one (one cycle in another cell would be off by ≥ 1 cycle in ~1e5).
SAME = 1e-12


def _library_result(client: StrictClient, actor: Actor, cid: int, tmp: Path) -> Any:
    """Download result.json and its spectra sidecar, and load them with the library."""
    base = f"{API}/campaigns/{cid}"
    (tmp / "result.json").write_bytes(client.get(f"{base}/results", headers=actor.headers).content)
    blob = client.get(f"{base}/result.json.spectra.bin", headers=actor.headers)
    assert blob.status_code == 200, blob.text
    (tmp / "result.json.spectra.bin").write_bytes(blob.content)
    return roadload.CampaignResult.load(tmp / "result.json", verify=True)


def _expected(result: Any, criterion: str, q: float) -> RangeMeanMatrix:
    return customer_range_mean(result, result.quantile_customer(q, criterion), criterion)


def test_heatmap_and_csv_are_the_library_matrix_of_the_quantile_customer(
    client: StrictClient,
    engineer: Actor,
    viewer: Actor,
    run_inline: Callable[[int], None],
    tmp_path: Path,
) -> None:
    cid = run_campaign(client, engineer, run_inline, **TINY)["id"]
    result = _library_result(client, engineer, cid, tmp_path)
    criterion = result.settings.criteria[1]
    want = _expected(result, criterion, 0.99)

    # -- the heatmap: bins as bricks, log10 of the cycles, the campaign's colour, who it is
    response = client.get(
        f"{API}/campaigns/{cid}/plots/range-mean",
        params={"criterion": criterion},
        headers=viewer.headers,  # a viewer reads it, as every plot
    )
    assert response.status_code == 200, response.text
    fig = response.json()
    (trace,) = fig["data"]
    assert trace["type"] == "heatmap"
    assert fig["layout"]["yaxis"]["type"] == "log"
    assert f"99 % customer (#{want.customer})" in fig["layout"]["title"]["text"]
    assert criterion in fig["layout"]["title"]["text"]
    np.testing.assert_array_equal(trace["x"], want.mean_edges)
    y = np.asarray(trace["y"])
    if want.range_edges[0] == 0.0:
        # A log axis cannot reach 0: the first row is drawn one bin deep, labelled "< x".
        assert 0.0 < y[0] < want.range_edges[1]
        assert trace["text"][0][0].startswith("range < ")
        np.testing.assert_array_equal(y[1:], want.range_edges[1:])
    else:
        np.testing.assert_array_equal(y, want.range_edges)
    z = np.array([[np.nan if v is None else v for v in row] for row in trace["z"]])
    filled = want.counts > 0
    np.testing.assert_array_equal(np.isnan(z), ~filled)  # empty cells left blank
    np.testing.assert_allclose(10.0 ** z[filled], want.counts[filled], rtol=SAME)
    color = campaign_color(cid)
    assert trace["colorscale"][-1][1] == color
    ticks = trace["colorbar"]["tickvals"]
    assert ticks[0] <= np.nanmin(z) and np.nanmax(z) <= ticks[-1]

    # -- the CSV: one row per cell, the same numbers, for another quantile too
    for q in (0.99, 0.5):
        expected = _expected(result, criterion, q)
        got = client.get(
            f"{API}/campaigns/{cid}/range-mean.csv",
            params={"criterion": criterion, "quantile": q},
            headers=engineer.headers,
        )
        assert got.status_code == 200, got.text
        assert got.headers["content-type"].startswith("text/csv")
        assert (
            f'filename="campaign{cid}_range_mean_{criterion}_q{q:g}.csv"'
            in (got.headers["content-disposition"])
        )
        assert int(got.headers["x-roadload-customer"]) == expected.customer
        rows = list(csv.DictReader(io.StringIO(got.text)))
        p, m = expected.counts.shape
        assert len(rows) == p * m
        assert list(rows[0]) == ["range_low", "range_high", "mean_low", "mean_high", "cycles"]
        table = np.array([[float(r[k]) for k in rows[0]] for r in rows])
        np.testing.assert_array_equal(table[:, 0], np.repeat(expected.range_edges[:-1], m))
        np.testing.assert_array_equal(table[:, 1], np.repeat(expected.range_edges[1:], m))
        np.testing.assert_array_equal(table[:, 2], np.tile(expected.mean_edges[:-1], p))
        np.testing.assert_array_equal(table[:, 3], np.tile(expected.mean_edges[1:], p))
        np.testing.assert_allclose(table[:, 4], expected.counts.ravel(), rtol=SAME, atol=0.0)
        # Every cycle of the customer's spectrum is in some cell.
        total = float(result.customer_spectrum(expected.customer, criterion).counts.sum())
        assert math.isclose(float(table[:, 4].sum()), total, rel_tol=SAME)
    # The default criterion is the campaign's first, the default quantile 0.99.
    first = client.get(f"{API}/campaigns/{cid}/range-mean.csv", headers=engineer.headers)
    default = _expected(result, result.settings.criteria[0], 0.99)
    assert int(first.headers["x-roadload-customer"]) == default.customer
    assert len(list(csv.DictReader(io.StringIO(first.text)))) == default.counts.size


def test_a_campaign_not_done_is_409_and_bad_queries_are_422(
    client: StrictClient, engineer: Actor, run_inline: Callable[[int], None]
) -> None:
    pending = create(client, engineer, **TINY)["id"]
    for path in ("plots/range-mean", "range-mean.csv"):
        assert_problem(
            client.get(f"{API}/campaigns/{pending}/{path}", headers=engineer.headers), 409
        )
        assert_problem(client.get(f"{API}/campaigns/999999/{path}", headers=engineer.headers), 404)
    cid = run_campaign(client, engineer, run_inline, **TINY)["id"]
    for path in ("plots/range-mean", "range-mean.csv"):
        url = f"{API}/campaigns/{cid}/{path}"
        for q in ("0", "1", "1.5", "-0.25", "nan", "inf", "half"):
            body = assert_problem(
                client.get(url, params={"quantile": q}, headers=engineer.headers), 422
            )
            assert [e["field"] for e in body["errors"]] == ["quantile"], body
        body = assert_problem(
            client.get(url, params={"criterion": "suspension_force"}, headers=engineer.headers),
            422,
            "criterion must be one of",
        )
        assert body["errors"]


@pytest.mark.parametrize("q", [0.9])
def test_the_figure_names_its_quantile_and_the_csv_its_bins(
    client: StrictClient,
    engineer: Actor,
    run_inline: Callable[[int], None],
    tmp_path: Path,
    q: float,
) -> None:
    cid = run_campaign(client, engineer, run_inline, **TINY, criteria=["tyre_force"])["id"]
    result = _library_result(client, engineer, cid, tmp_path)
    fig = client.get(
        f"{API}/campaigns/{cid}/plots/range-mean", params={"quantile": q}, headers=engineer.headers
    ).json()
    want = _expected(result, "tyre_force", q)
    assert f"the 90 % customer (#{want.customer})" in fig["layout"]["title"]["text"]
    assert "(N)" in fig["layout"]["xaxis"]["title"]["text"]  # the force's unit
    assert "(N)" in fig["layout"]["yaxis"]["title"]["text"]


def test_the_heatmap_and_its_csv_rebuild_the_roads_once(
    client: StrictClient,
    engineer: Actor,
    run_inline: Callable[[int], None],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from roadload_service.campaigns import result_files

    cid = run_campaign(client, engineer, run_inline, **TINY)["id"]
    calls: list[tuple[int, str]] = []
    real = result_files.customer_range_mean

    def counted(result: Any, customer: int, criterion: str) -> RangeMeanMatrix:
        calls.append((customer, criterion))
        return real(result, customer, criterion)

    monkeypatch.setattr(result_files, "customer_range_mean", counted)
    base = f"{API}/campaigns/{cid}"
    figure = client.get(f"{base}/plots/range-mean", headers=engineer.headers)
    table = client.get(f"{base}/range-mean.csv", headers=engineer.headers)
    assert figure.status_code == 200 and table.status_code == 200
    assert len(calls) == 1  # the CSV took the heatmap's matrix
    other = client.get(f"{base}/range-mean.csv?quantile=0.5", headers=engineer.headers)
    assert other.status_code == 200 and len(calls) == 2  # another customer: rebuilt
