"""The paper end to end over HTTP with real workers, on the embedded and the production setup.

The acceptance line of the service issue: log in; campaigns for A, B and A with kt × 1.25 (as a
variant); a comparison with A as reference; every plot; B and the stiff tyre show shorter lives
than A. Everything goes through ``roadload api`` (real HTTP, httpx) and ``roadload worker``
subprocesses (see conftest.py); the in-process reference is `roadload.run_campaign`, i.e. what
``roadload campaign run`` computes for the same seed and settings.
"""

from __future__ import annotations

import time
import uuid
from dataclasses import dataclass
from functools import cache
from typing import Any

import httpx
import numpy as np
import pytest

import roadload
from tests.e2e.conftest import ADMIN_PASSWORD, Stack

API = "/api/v1"
SEED = 1
SETTINGS: dict[str, Any] = {
    "simulations_per_situation": 8,
    "profile_length_km": 2.0,
    "virtual_customers": 500,
    "bootstrap_replicates": 100,
}
CRITERIA = ("sprung_acceleration", "unsprung_acceleration")
LIFE_QUANTILES = ("0.5", "0.9", "0.99")
CAMPAIGN_TIMEOUT_S = 90.0
TERMINAL = ("succeeded", "failed", "cancelled")


def _plain(value: Any) -> Any:
    """``value`` with numpy arrays and scalars as the lists and floats JSON gives back."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


@cache
def in_process_a() -> dict[str, Any]:
    """The library's result for region A, the default vehicle, SETTINGS and SEED."""
    result = roadload.run_campaign(
        roadload.reference_region("A"),
        roadload.DEFAULT_VEHICLE,
        roadload.CampaignSettings(**SETTINGS),  # type: ignore[arg-type]
        SEED,
    )
    return dict(_plain(result.to_dict()))


@dataclass
class Paper:
    """What the paper's workflow produced on one setup."""

    stack: Stack
    http: httpx.Client
    campaigns: dict[str, dict[str, Any]]  # "A", "B", "A kt x1.25" -> the finished campaign
    results: dict[str, dict[str, Any]]
    comparisons: dict[str, dict[str, Any]]  # criterion -> GET /comparisons/{id}
    elapsed_s: float

    def get(self, path: str, **params: Any) -> httpx.Response:
        response = self.http.get(API + path, params=params)
        assert response.status_code == 200, (path, response.status_code, response.text)
        return response


def _ok(response: httpx.Response, status: int, stack: Stack) -> dict[str, Any]:
    assert response.status_code == status, (
        f"{response.request.method} {response.request.url}: {response.status_code} "
        f"{response.text}\n{stack.logs()}"
    )
    body: dict[str, Any] = response.json()
    return body


def _post(http: httpx.Client, path: str, **kw: Any) -> httpx.Response:
    """POST once, with an ``Idempotency-Key`` as a careful client sends it.

    No retry: a 503 here (e.g. SQLite's "database is locked" while a worker commits) is a
    service bug and fails the test.
    """
    headers = {"Idempotency-Key": uuid.uuid4().hex} if path != "/auth/token" else {}
    return http.post(API + path, headers=headers, **kw)


def _wait_succeeded(stack: Stack, http: httpx.Client, campaign_id: int) -> dict[str, Any]:
    deadline = time.monotonic() + CAMPAIGN_TIMEOUT_S
    while True:
        got = _ok(http.get(f"{API}/campaigns/{campaign_id}"), 200, stack)
        if got["status"] in TERMINAL:
            assert got["status"] == "succeeded", f"{got}\n{stack.logs()}"
            return got
        if time.monotonic() > deadline:
            raise AssertionError(
                f"campaign {campaign_id} not done after {CAMPAIGN_TIMEOUT_S:g} s: {got}\n"
                f"{stack.logs()}"
            )
        assert stack.worker.running(), stack.logs()
        time.sleep(0.2)


@pytest.fixture(scope="module")
def paper(stack: Stack) -> Any:
    """Log in, run A, B and A with kt × 1.25 on the workers, compare them with A as reference."""
    t0 = time.monotonic()
    with stack.client() as http:
        # Log in (OAuth2 password form) as the seeded admin.
        token = _ok(
            http.post(f"{API}/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD}),
            200,
            stack,
        )
        assert token["token_type"] == "bearer"
        http.headers["Authorization"] = f"Bearer {token['access_token']}"

        created: dict[str, dict[str, Any]] = {}
        for region in ("A", "B"):
            body = {"region": region, "seed": SEED, "name": region, **SETTINGS}
            created[region] = _ok(_post(http, "/campaigns", json=body), 202, stack)
        variant = {"vehicle_overrides": {"tyre_stiffness_factor": 1.25}, "name": "A kt x1.25"}
        created["A kt x1.25"] = _ok(
            _post(http, f"/campaigns/{created['A']['id']}/variants", json=variant),
            202,
            stack,
        )
        # The three are queued at once and run on the worker's two pool processes; polling
        # them one after the other waits no longer than for the slowest.
        done = {name: _wait_succeeded(stack, http, c["id"]) for name, c in created.items()}
        results = {
            name: _ok(http.get(f"{API}/campaigns/{c['id']}/results"), 200, stack)
            for name, c in done.items()
        }
        ids = [done[name]["id"] for name in ("A", "B", "A kt x1.25")]
        comparisons = {}
        for criterion in CRITERIA:
            body = {
                "campaign_ids": ids,
                "reference_campaign_id": done["A"]["id"],
                "design_quantile": 0.99,
                "criterion": criterion,
            }
            made = _ok(_post(http, "/comparisons", json=body), 201, stack)
            comparisons[criterion] = _ok(http.get(f"{API}/comparisons/{made['id']}"), 200, stack)
        yield Paper(stack, http, done, results, comparisons, time.monotonic() - t0)


# -- the tests --------------------------------------------------------------------------------
def test_login_is_required(stack: Stack) -> None:
    with stack.client() as http:
        assert http.get(f"{API}/campaigns").status_code == 401
        wrong = {"username": "admin", "password": "not the password"}
        assert http.post(f"{API}/auth/token", data=wrong).status_code == 401


def test_campaigns_succeed_on_the_workers(paper: Paper) -> None:
    a, b, stiff = (paper.campaigns[k] for k in ("A", "B", "A kt x1.25"))
    assert (a["region"], b["region"], stiff["region"]) == ("A", "B", "A")
    for campaign in (a, b, stiff):
        assert campaign["status"] == "succeeded" and campaign["progress"] == 1.0
        assert campaign["chunks_done"] == campaign["chunks_total"] >= 1
        assert campaign["error"] is None and campaign["seed"] == SEED
        for key, value in SETTINGS.items():
            assert campaign["settings"][key] == value, key
    # The variant: A's seed, dataset version and settings, only the tyre changed.
    assert stiff["parent_id"] == a["id"]
    assert stiff["vehicle_overrides"] == {"tyre_stiffness_factor": 1.25}
    assert stiff["dataset_version_id"] == a["dataset_version_id"]
    assert stiff["settings"] == a["settings"]
    assert a["vehicle_overrides"] == {} and b["vehicle_overrides"] == {}
    print(f"\n[{paper.stack.name}] login → 3 campaigns → 2 comparisons: {paper.elapsed_s:.1f} s")


def test_results_equal_the_in_process_run(paper: Paper) -> None:
    doc = paper.results["A"]
    expected = in_process_a()
    assert doc["kind"] == "roadload.campaign_result"
    assert doc["seed"] == SEED and doc["region"] == "A"
    assert doc["settings"] == expected["settings"]
    for key in ("simulations", "customers", "quantiles"):
        assert doc[key] == expected[key], key
    # The variant drove the same roads at the same speeds (common random numbers).
    assert paper.results["A kt x1.25"]["draws"] == doc["draws"]
    assert paper.results["A kt x1.25"]["simulations"] != doc["simulations"]


@pytest.mark.parametrize("criterion", CRITERIA)
def test_b_and_the_stiff_tyre_live_shorter_than_a(paper: Paper, criterion: str) -> None:
    comparison = paper.comparisons[criterion]
    a, b, stiff = (paper.campaigns[k]["id"] for k in ("A", "B", "A kt x1.25"))
    assert comparison["criterion"] == criterion and comparison["reference_campaign_id"] == a
    assert comparison["campaign_ids"] == [a, b, stiff]
    tables = {t["campaign_id"]: t for t in comparison["result"]["tables"]}
    assert list(tables) == [a, b, stiff]
    life = {cid: t["life_km"] for cid, t in tables.items()}
    # The reference's design customer lives exactly the target mileage.
    mileage = paper.campaigns["A"]["settings"]["mileage_km"]
    assert life[a]["0.99"] == pytest.approx(mileage)
    for q in LIFE_QUANTILES:
        assert life[b][q] < life[a][q], (criterion, q, life)
        assert life[stiff][q] < life[a][q], (criterion, q, life)
    assert tables[stiff]["paired"] is True


def _assert_has_data(figure: dict[str, Any], what: str, traces: int | None = None) -> None:
    assert set(figure) >= {"data", "layout"}, what
    assert figure["data"], f"{what}: no traces"
    if traces is not None:
        assert len(figure["data"]) == traces, what
    for trace in figure["data"]:
        x, y = trace.get("x"), trace.get("y")
        assert x and y and len(x) == len(y), (what, trace.get("name"))
        numbers = [v for v in (*x, *y) if not isinstance(v, str)]
        assert numbers and np.all(np.isfinite(np.asarray(numbers, dtype=float))), what


def test_every_plot(paper: Paper) -> None:
    for name, campaign in paper.campaigns.items():
        base = f"/campaigns/{campaign['id']}/plots"
        for criterion in CRITERIA:
            for plot in ("quantile", "convergence"):
                figure = paper.get(f"{base}/{plot}", criterion=criterion).json()
                _assert_has_data(figure, f"{name} {plot} {criterion}")
            one = paper.get(f"{base}/contributions", criterion=criterion).json()
            _assert_has_data(one, f"{name} contributions {criterion}", traces=1)
        both = paper.get(f"{base}/contributions").json()
        _assert_has_data(both, f"{name} contributions", traces=len(CRITERIA))
        # The population curve is the result's virtual customers, in order.
        figure = paper.get(f"{base}/quantile", criterion="sprung_acceleration").json()
        damage = paper.results[name]["customers"]["sprung_acceleration"]
        assert figure["data"][0]["x"] == sorted(damage)
    for criterion, comparison in paper.comparisons.items():
        base = f"/comparisons/{comparison['id']}/plots"
        overlay = paper.get(f"{base}/quantile").json()
        _assert_has_data(overlay, f"comparison quantile {criterion}", traces=3)
        life = paper.get(f"{base}/life").json()
        # One curve and one marker trace per campaign, and the target-mileage line.
        _assert_has_data(life, f"comparison life {criterion}", traces=7)
