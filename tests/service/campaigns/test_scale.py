"""Large results through the API: lazy per-customer arrays, paged customers, streamed CSV.

A synthetic result of 200 000 virtual customers (above `roadload.INLINE_CUSTOMERS_MAX`, so its
per-customer arrays live in ``result.json.customers.bin``) is written straight into a
campaign's data directory with `roadload.CampaignResult.save`, and the campaign is marked
succeeded; the result page, the quantile plot, the customer pages and the CSV must all answer
from it without the arrays ever going through a JSON parser.
"""

from __future__ import annotations

import csv
import io
import mmap
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest
from fastapi import FastAPI
from scipy.special import ndtri

import roadload
from roadload_service.campaigns import customers, plots, result_files
from roadload_service.campaigns.models import Campaign
from roadload_service.campaigns.storage import result_relpath
from roadload_service.jobs import service as jobs
from roadload_service.jobs.models import Job, JobKind, JobStatus
from roadload_service.jobs.reporter import Reporter
from roadload_service.settings import Settings
from tests.service.api.conftest import Actor, StrictClient, assert_problem
from tests.service.factories import make_campaign

from .conftest import SMALL
from .synthetic import synthetic_result

LARGE_M = 200_000
SMALL_M = 3_000
V1 = "/api/v1"


@dataclass
class Stored:
    """A succeeded campaign whose result was written directly into its data directory."""

    id: int
    result: roadload.CampaignResult
    path: Path


@pytest.fixture(scope="module")
def large_result() -> roadload.CampaignResult:
    return synthetic_result(LARGE_M, seed=20261216)


@pytest.fixture(scope="module")
def small_result() -> roadload.CampaignResult:
    return synthetic_result(SMALL_M, seed=7)


@pytest.fixture
def store(app: FastAPI, settings: Settings) -> Callable[..., Stored]:
    """Return a function storing a result as a succeeded campaign's (through the factories).

    ``inline_max`` is `roadload.CampaignResult.save`'s: a small result may be given a sidecar.
    """

    def run(result: roadload.CampaignResult, inline_max: int | None = None) -> Stored:
        with app.state.sessionmaker() as session:
            campaign = make_campaign(session, settings.data_dir)
            campaign.settings = result.settings.to_dict()
            job = Job(
                kind=JobKind.CAMPAIGN.value,
                status=JobStatus.RUNNING.value,
                owner_id=campaign.owner_id,
            )
            session.add(job)
            session.flush()
            campaign.job_id = job.id
            relpath = result_relpath(campaign.id)
            path = settings.data_dir / relpath
            path.parent.mkdir(parents=True, exist_ok=True)
            result.save(path, inline_max=inline_max)
            assert jobs.mark_succeeded(session, job.id)
            campaign.result_path = relpath
            session.commit()
            return Stored(campaign.id, result, path)

    return run


@pytest.fixture
def parsed_sizes(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[int]]:
    """Record the size of every text orjson parses (the service's and the core's readers)."""
    sizes: list[int] = []
    real = orjson.loads

    def spy(data: Any) -> Any:
        sizes.append(len(data))
        return real(data)

    result_files.clear_caches()
    monkeypatch.setattr(orjson, "loads", spy)
    yield sizes
    result_files.clear_caches()


def _mapped(array: np.ndarray[Any, Any]) -> bool:
    """Whether an array's memory is a file mapping (a view of one, at any depth)."""
    base: Any = array
    while base is not None:
        if isinstance(base, (mmap.mmap, np.memmap)):
            return True
        base = getattr(base, "base", None)
    return False


# -- figures --------------------------------------------------------------------------------
def test_a_million_point_trace_is_thinned_keeping_both_tails_exactly() -> None:
    rng = np.random.default_rng(12)
    n = 1_000_000
    damage = rng.lognormal(size=n)
    doc = {
        "customers": {"c": damage},
        "settings": {"basquin_beta": 6.0, "mileage_km": 200_000.0, "design_quantile": 0.99},
    }
    curve = plots.quantile_figure([("big", doc)], "c", show_interval=False)["data"][0]
    x, y = np.asarray(curve["x"]), np.asarray(curve["y"])
    assert len(x) == len(y) <= plots.MAX_CURVE_POINTS
    ordered = np.sort(damage)
    k = plots.TAIL_POINTS
    # Both tails are the very order statistics, at their own Hazen positions: equality, not
    # closeness (they are copied, not interpolated).
    assert x[0] == damage.min() and x[-1] == damage.max()
    assert np.array_equal(x[:k], ordered[:k]) and np.array_equal(x[-k:], ordered[-k:])
    ranks = np.arange(n - k, n)
    assert np.array_equal(y[-k:], ndtri((ranks + 0.5) / n))
    # The middle is an even subsample: sorted, and every point is one of the population's.
    assert np.all(np.diff(x) >= 0) and np.isin(x, ordered).all()


def test_the_top_percent_is_exact_up_to_a_hundred_thousand_customers() -> None:
    rng = np.random.default_rng(13)
    n = 100_000
    damage = rng.lognormal(size=n)
    doc = {"customers": {"c": damage}, "settings": {"basquin_beta": 6.0, "mileage_km": 1.0}}
    x = plots.quantile_figure([("m", doc)], "c", show_interval=False)["data"][0]["x"]
    assert len(x) == plots.MAX_CURVE_POINTS
    top = np.sort(damage)[-n // 100 :]  # everything above the 99 % level
    assert np.array_equal(x[-len(top) :], top)


def test_the_life_curve_is_thinned_the_same_way() -> None:
    rng = np.random.default_rng(14)
    damage = rng.lognormal(size=300_000)
    doc = {"customers": {"c": damage}}
    comparison = {
        "criterion": "c",
        "target_damage": 2.0,
        "mileage_km": 1000.0,
        "design_quantile": 0.99,
        "quantiles": ["0.5"],
        "tables": [{"life_km": {"0.5": 1.0}}],
    }
    curve = plots.life_figure(comparison, [("m", doc)])["data"][0]
    assert len(curve["x"]) <= plots.MAX_CURVE_POINTS
    # The most damaged customer is the shortest life, the last point, at 100 %.
    assert curve["x"][-1] == 100.0 and curve["y"][-1] == 2.0 / damage.max() * 1000.0


# -- a 200 000-customer result through the API --------------------------------------------
def test_a_large_result_is_served_from_its_sidecar(
    app: FastAPI,
    settings: Settings,
    store: Callable[..., Stored],
    large_result: roadload.CampaignResult,
    client: StrictClient,
    viewer: Actor,
    parsed_sizes: list[int],
) -> None:
    stored = store(large_result)
    stored_doc = orjson.loads(stored.path.read_bytes())
    sidecar = stored.path.with_name("result.json.customers.bin")
    assert "customer_arrays" in stored_doc and sidecar.is_file()
    assert not set(result_files.CUSTOMER_KEYS) & stored_doc.keys()
    parsed_sizes.clear()
    base = f"{V1}/campaigns/{stored.id}"
    h = viewer.headers

    page = client.get(f"{base}/results", headers=h)
    assert page.status_code == 200 and page.content == stored.path.read_bytes()

    criterion = large_result.settings.criteria[0]
    damage = np.asarray(large_result.customers[criterion])
    fig = client.get(f"{base}/plots/quantile", params={"criterion": criterion}, headers=h)
    assert fig.status_code == 200, fig.text
    curve = fig.json()["data"][0]
    assert len(curve["x"]) <= plots.MAX_CURVE_POINTS
    assert curve["x"][0] == damage.min() and curve["x"][-1] == damage.max()

    first = client.get(f"{base}/customers", headers=h)
    assert first.status_code == 200, first.text
    body = first.json()
    assert body["total"] == LARGE_M and body["limit"] == 100 and len(body["items"]) == 100
    assert body["links"]["prev"] is None and "offset=100" in body["links"]["next"]
    sims = large_result.customer_simulation
    usage = 100.0 * large_result.population.usage
    for item in body["items"][::33]:
        i = item["customer"]
        assert item["simulated_customer"] == sims[i]
        assert item["damage"] == {c: large_result.customers[c][i] for c in item["damage"]}
        assert list(item["usage_percent"].values()) == usage[i].tolist()
    assert [item["customer"] for item in body["items"]] == list(range(100))

    streamed = client.get(f"{base}/results.csv", headers=h)
    assert streamed.status_code == 200
    # A StreamingResponse sends no Content-Length: the text was never made whole.
    assert "content-length" not in streamed.headers
    rows = list(csv.reader(io.StringIO(streamed.text)))
    criteria = list(large_result.settings.criteria)
    assert rows[0] == ["customer", "simulated_customer", *(f"damage_{c}" for c in criteria)]
    assert len(rows) == LARGE_M + 1
    table = np.array(rows[1:], dtype=np.float64)
    assert np.array_equal(table[:, 0], np.arange(LARGE_M))
    assert np.array_equal(table[:, 1], sims)
    for k, c in enumerate(criteria):  # repr round-trips float64 exactly
        assert np.array_equal(table[:, 2 + k], large_result.customers[c])

    # Every JSON text parsed was the small result.json, never the arrays.
    assert parsed_sizes and set(parsed_sizes) == {stored.path.stat().st_size}
    with app.state.sessionmaker() as session:
        campaign = session.get(Campaign, stored.id)
        assert campaign is not None
        arrays = result_files.customer_arrays(settings, campaign)
    assert all(_mapped(a) for a in arrays.damage.values())
    assert _mapped(arrays.usage_percent) and _mapped(arrays.simulation)


def test_the_sidecar_downloads_beside_result_json_and_loads(
    store: Callable[..., Stored],
    large_result: roadload.CampaignResult,
    client: StrictClient,
    viewer: Actor,
    tmp_path: Path,
) -> None:
    stored = store(large_result)
    base = f"{V1}/campaigns/{stored.id}"
    doc = client.get(f"{base}/results", headers=viewer.headers)
    blob = client.get(f"{base}/result.json.customers.bin", headers=viewer.headers)
    assert blob.status_code == 200
    assert blob.headers["content-type"] == "application/octet-stream"
    (tmp_path / "result.json").write_bytes(doc.content)
    (tmp_path / "result.json.customers.bin").write_bytes(blob.content)
    again = roadload.CampaignResult.load(tmp_path / "result.json", verify=True)
    for c, d in large_result.customers.items():
        assert np.array_equal(again.customers[c], d)
    assert np.array_equal(again.customer_simulation, large_result.customer_simulation)


def test_customer_pages_by_severity_and_at_the_end(
    store: Callable[..., Stored],
    large_result: roadload.CampaignResult,
    client: StrictClient,
    viewer: Actor,
) -> None:
    stored = store(large_result)
    url = f"{V1}/campaigns/{stored.id}/customers"
    c = large_result.settings.criteria[1]
    worst = client.get(
        url, params={"order": "severity", "criterion": c, "limit": 1000}, headers=viewer.headers
    ).json()
    expected = np.argsort(-large_result.customers[c], kind="stable")[:1000]
    assert [item["customer"] for item in worst["items"]] == expected.tolist()
    assert worst["criterion"] == c and worst["order"] == "severity"
    last = client.get(url, params={"offset": LARGE_M - 10, "limit": 50}, headers=viewer.headers)
    body = last.json()
    assert [item["customer"] for item in body["items"]] == list(range(LARGE_M - 10, LARGE_M))
    assert body["links"]["next"] is None and "offset=199940" in body["links"]["prev"]
    past = client.get(url, params={"offset": LARGE_M + 5}, headers=viewer.headers).json()
    assert past["items"] == [] and past["total"] == LARGE_M
    assert_problem(client.get(url, params={"limit": 1001}, headers=viewer.headers), 422)
    assert_problem(client.get(url, params={"limit": 0}, headers=viewer.headers), 422)
    assert_problem(
        client.get(url, params={"criterion": "nope"}, headers=viewer.headers), 422, "criterion"
    )
    assert client.get(url).status_code == 401


def test_a_small_result_stays_inline_and_has_no_sidecar(
    store: Callable[..., Stored],
    small_result: roadload.CampaignResult,
    client: StrictClient,
    viewer: Actor,
) -> None:
    stored = store(small_result)
    base = f"{V1}/campaigns/{stored.id}"
    doc = client.get(f"{base}/results", headers=viewer.headers).json()
    assert doc["customers"] == {c: d.tolist() for c, d in small_result.customers.items()}
    assert_problem(
        client.get(f"{base}/result.json.customers.bin", headers=viewer.headers), 404, "inline"
    )
    summary = client.get(f"{base}/summary", headers=viewer.headers).json()
    assert not set(result_files.CUSTOMER_KEYS) & summary.keys()
    assert summary["quantiles"] == doc["quantiles"]
    page = client.get(f"{base}/customers", params={"limit": 5, "offset": 7}, headers=viewer.headers)
    items = page.json()["items"]
    assert [item["simulated_customer"] for item in items] == doc["customer_simulation"][7:12]
    text = client.get(f"{base}/results.csv", headers=viewer.headers).text
    # The streamed CSV is the one the whole-text builder makes from the plain document.
    assert text == customers.customers_csv(doc)


def test_an_incomplete_sidecar_is_a_conflict_not_a_crash(
    store: Callable[..., Stored],
    large_result: roadload.CampaignResult,
    client: StrictClient,
    viewer: Actor,
) -> None:
    stored = store(large_result)
    sidecar = stored.path.with_name("result.json.customers.bin")
    with sidecar.open("r+b") as fh:
        fh.truncate(sidecar.stat().st_size - 8)
    result_files.clear_caches()
    base = f"{V1}/campaigns/{stored.id}"
    assert_problem(client.get(f"{base}/customers", headers=viewer.headers), 409, "sidecar")
    assert_problem(client.get(f"{base}/results.csv", headers=viewer.headers), 409, "sidecar")
    # The summary alone needs no array: the result page still answers.
    assert client.get(f"{base}/summary", headers=viewer.headers).status_code == 200


# -- the aggregation ------------------------------------------------------------------------
def test_the_aggregation_saves_through_the_core_and_reports_the_population_stage(
    client: StrictClient,
    engineer: Actor,
    settings: Settings,
    run_inline: Callable[[int], None],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Chunks count their progress with Reporter.add; only the population stage sets fractions.
    fractions: list[float] = []
    real = Reporter.set_fraction

    def record(self: Reporter, fraction: float) -> None:
        fractions.append(fraction)
        real(self, fraction)

    monkeypatch.setattr(Reporter, "set_fraction", record)
    body = {"region": "A", "seed": 11, "chunk_size": 2, **SMALL}
    created = client.post(f"{V1}/campaigns", json=body, headers=engineer.headers)
    assert created.status_code == 202, created.text
    cid = created.json()["id"]
    run_inline(cid)
    assert fractions and fractions == sorted(fractions) and fractions[-1] == 1.0
    stored = settings.data_dir / result_relpath(cid)
    result = roadload.CampaignResult.load(stored)
    doc = client.get(f"{V1}/campaigns/{cid}/results", headers=engineer.headers)
    assert doc.content == stored.read_bytes()
    assert doc.json()["schema_version"] == roadload.SCHEMA_VERSION
    # 200 customers: inline, and no sidecar left beside it.
    assert not stored.with_name("result.json.customers.bin").exists()
    page = client.get(f"{V1}/campaigns/{cid}/customers", headers=engineer.headers).json()
    assert page["total"] == SMALL["virtual_customers"]
    first = page["items"][0]
    assert first["simulated_customer"] == result.customer_simulation[0]
    assert first["damage"] == {c: d[0] for c, d in result.customers.items()}


def test_a_comparison_of_sidecar_results_reads_their_sidecars(
    store: Callable[..., Stored],
    small_result: roadload.CampaignResult,
    client: StrictClient,
    engineer: Actor,
) -> None:
    # A comparison's bootstrap costs seconds at 200 000 customers; 3 000 customers given a
    # sidecar (inline_max) take the same reading path.
    other = synthetic_result(SMALL_M, seed=99)
    a, b = store(small_result, inline_max=1000), store(other, inline_max=1000)
    assert a.path.with_name("result.json.customers.bin").is_file()
    criterion = small_result.settings.criteria[0]
    body = {
        "campaign_ids": [a.id, b.id],
        "reference_campaign_id": a.id,
        "design_quantile": 0.99,
        "criterion": criterion,
    }
    created = client.post(f"{V1}/comparisons", json=body, headers=engineer.headers)
    assert created.status_code == 201, created.text
    comparison = created.json()
    # The reference's target is its own design quantile, from its mapped customers.
    expected = roadload.compare(
        {str(a.id): small_result, str(b.id): other}, str(a.id), criterion=criterion
    ).to_dict()
    assert comparison["result"]["target_damage"] == expected["target_damage"]
    for plot in ("quantile", "life"):
        url = f"{V1}/comparisons/{comparison['id']}/plots/{plot}"
        fig = client.get(url, headers=engineer.headers)
        assert fig.status_code == 200, fig.text
        curves = [t for t in fig.json()["data"] if t["name"] in {f"#{i} A" for i in (a.id, b.id)}]
        assert len(curves) == 2
        assert all(len(t["x"]) <= plots.MAX_CURVE_POINTS for t in curves)
