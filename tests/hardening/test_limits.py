"""Resource limits: each refusal has its status, its problem+json detail and its headers.

Each test builds an app with only the limit it exercises lowered (`limited_app`); the requests
that should get past a limit are chosen to stop right after it (an unknown region is a 422 of
the campaign service), so no campaign is run and no worker is needed.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any, get_type_hints

import pytest
from fastapi import FastAPI
from sqlalchemy import Engine, update
from sqlalchemy.orm import Session

from roadload import N_SITUATIONS
from roadload_service.api.deps import Page
from roadload_service.api.limits import (
    ACTIVE_JOBS_RETRY_AFTER_S,
    MAX_TRACKED_KEYS,
    TokenBucket,
    campaign_samples,
)
from roadload_service.app import iter_routes
from roadload_service.campaigns import service as campaigns
from roadload_service.jobs.models import Job, JobKind, JobStatus
from roadload_service.settings import Settings
from tests.service.api.conftest import PASSWORD, Actor, StrictClient, assert_problem

from .figures import record

CAMPAIGNS = "/api/v1/campaigns"
# Passes every limit, then fails in the campaign service: the region does not exist.
NOWHERE: dict[str, Any] = {"region": "no-such-region", "simulations_per_situation": 2}
TINY: dict[str, Any] = {
    "simulations_per_situation": 2,
    "profile_length_km": 0.2,
    "virtual_customers": 50,
    "bootstrap_replicates": 20,
}
ClientFactory = Callable[..., StrictClient]
refusals: list[str] = []


@pytest.fixture(scope="module", autouse=True)
def _record_refusals() -> Any:
    yield
    # pytest may tear this down more than once (it regroups tests by backend): each record
    # counts the refusals since the previous one, so their sum counts each once.
    record("limit refusals checked", len(refusals))
    refusals.clear()


def refused(response: Any, status: int, contains: str = "") -> dict[str, Any]:
    body = assert_problem(response, status, contains)
    refusals.append(f"{response.request.method} {response.request.url.path} {status}")
    return body


def retry_after(response: Any) -> int:
    seconds = int(response.headers["Retry-After"])
    assert seconds >= 1
    assert response.json()["retry_after_s"] == seconds
    return seconds


# -- the token bucket ---------------------------------------------------------------------------
class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_bucket_allows_a_burst_then_refills_at_the_rate() -> None:
    clock = FakeClock()
    bucket = TokenBucket(6, clock=clock)  # one token every 10 s
    assert [bucket.take("a") for _ in range(6)] == [0.0] * 6
    assert bucket.take("a") == pytest.approx(10.0)
    clock.now += 4.0
    assert bucket.take("a") == pytest.approx(6.0)  # refused requests take nothing
    clock.now += 6.0
    assert bucket.take("a") == 0.0
    assert bucket.take("a") > 0
    assert bucket.take("b") == 0.0  # buckets are per key
    clock.now += 3600.0  # a long pause refills to the burst size, no further
    assert [bucket.take("a") for _ in range(6)] == [0.0] * 6
    assert bucket.take("a") > 0


def test_bucket_of_rate_zero_never_refuses() -> None:
    bucket = TokenBucket(0)
    assert all(bucket.take("a") == 0.0 for _ in range(1000))


def test_bucket_forgets_idle_keys() -> None:
    clock = FakeClock()
    bucket = TokenBucket(60, clock=clock)
    for i in range(MAX_TRACKED_KEYS):
        bucket.take(f"old{i}")
    clock.now += 120.0  # every old bucket is full again
    bucket.take("new")
    assert len(bucket._buckets) == 1


# -- sign-in rate -------------------------------------------------------------------------------
def test_login_rate_is_429_with_retry_after(limited_app: ClientFactory, engineer: Actor) -> None:
    client = limited_app(login_rate_per_minute=3)
    form = {"username": engineer.user.username, "password": "wrong"}
    for _ in range(2):
        assert_problem(client.post("/api/v1/auth/token", data=form), 401)
    # Right or wrong, every attempt counts, and both sign-in routes share the address's bucket.
    good = {"username": engineer.user.username, "password": PASSWORD}
    assert client.post("/api/v1/auth/session", json=good).status_code == 200
    for path, kwargs in (
        ("/api/v1/auth/token", {"data": good}),
        ("/api/v1/auth/session", {"json": good}),
    ):
        response = client.post(path, **kwargs)  # type: ignore[arg-type]
        body = refused(response, 429, "too many sign-in attempts")
        assert "3 a minute" in body["detail"] and body["limit"] == 3
        assert retry_after(response) == 20  # one token every 20 s


# -- job submission rate ------------------------------------------------------------------------
def _tiny_campaign(app: FastAPI, settings: Settings, owner_id: int) -> int:
    """Store a small campaign without sending it (no worker runs here)."""
    with app.state.sessionmaker() as session:
        campaign = campaigns.create_campaign(
            session,
            settings,
            owner_id=owner_id,
            region="A",
            settings_overrides=TINY,
            enqueue=False,
        )
        return campaign.id


def test_submit_rate_is_per_user(
    limited_app: ClientFactory,
    app: FastAPI,
    settings: Settings,
    engineer: Actor,
    other_engineer: Actor,
) -> None:
    parent = _tiny_campaign(app, settings, engineer.id)
    client = limited_app(submit_rate_per_minute=2)
    for _ in range(2):
        assert_problem(client.post(CAMPAIGNS, json=NOWHERE, headers=engineer.headers), 422)
    response = client.post(CAMPAIGNS, json=NOWHERE, headers=engineer.headers)
    body = refused(response, 429, "too many job submissions")
    assert body["limit"] == 2
    assert retry_after(response) == 30
    # A variant is a submission too.
    variant = client.post(f"{CAMPAIGNS}/{parent}/variants", json={}, headers=engineer.headers)
    refused(variant, 429, "too many job submissions")
    # Another user has a bucket of their own.
    assert_problem(client.post(CAMPAIGNS, json=NOWHERE, headers=other_engineer.headers), 422)


# -- active jobs --------------------------------------------------------------------------------
def _add_jobs(engine: Engine, owner_id: int, statuses: list[JobStatus]) -> list[int]:
    with Session(engine) as session:
        jobs = [
            Job(kind=JobKind.CAMPAIGN.value, status=s.value, owner_id=owner_id) for s in statuses
        ]
        session.add_all(jobs)
        session.commit()
        return [job.id for job in jobs]


def test_active_jobs_per_user_is_429(
    limited_app: ClientFactory, engine: Engine, engineer: Actor, other_engineer: Actor
) -> None:
    client = limited_app(max_active_jobs_per_user=2)
    finished = [JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.CANCELLED]
    _add_jobs(engine, engineer.id, finished)  # finished jobs do not count
    assert_problem(client.post(CAMPAIGNS, json=NOWHERE, headers=engineer.headers), 422)
    ids = _add_jobs(engine, engineer.id, [JobStatus.QUEUED, JobStatus.RUNNING])
    response = client.post(CAMPAIGNS, json=NOWHERE, headers=engineer.headers)
    body = refused(response, 429, "2 queued or running jobs and the limit is 2")
    assert body["active"] == 2 and body["limit"] == 2
    assert retry_after(response) == ACTIVE_JOBS_RETRY_AFTER_S
    assert_problem(client.post(CAMPAIGNS, json=NOWHERE, headers=other_engineer.headers), 422)
    with Session(engine) as session:
        session.execute(
            update(Job).where(Job.id == ids[0]).values(status=JobStatus.SUCCEEDED.value)
        )
        session.commit()
    assert_problem(client.post(CAMPAIGNS, json=NOWHERE, headers=engineer.headers), 422)


def test_an_idempotent_retry_after_429_is_not_a_replay_of_the_refusal(
    limited_app: ClientFactory, engine: Engine, engineer: Actor
) -> None:
    client = limited_app(max_active_jobs_per_user=1)
    [job_id] = _add_jobs(engine, engineer.id, [JobStatus.QUEUED])
    headers = {**engineer.headers, "Idempotency-Key": "limits-retry-1"}
    refused(client.post(CAMPAIGNS, json=NOWHERE, headers=headers), 429)
    with Session(engine) as session:
        session.execute(update(Job).where(Job.id == job_id).values(status="succeeded"))
        session.commit()
    # The refusal released the key: the same request now runs (and meets the missing region).
    assert_problem(client.post(CAMPAIGNS, json=NOWHERE, headers=headers), 422, "no-such-region")


# -- campaign size ------------------------------------------------------------------------------
def test_campaign_samples_counts_customers_situations_and_samples_per_profile() -> None:
    assert campaign_samples({}) == 50 * N_SITUATIONS * 20_000 / 0.05  # the paper's campaign
    figure = campaign_samples(
        {"simulations_per_situation": 10, "profile_length_km": 1.5, "spatial_step_m": 0.025}
    )
    assert figure == 10 * N_SITUATIONS * 60_000
    # Invalid settings are left to the campaign service, which names the bad value.
    assert campaign_samples({"simulations_per_situation": -1}) is None
    assert campaign_samples({"no_such_setting": 1}) is None


def test_campaign_size_is_422_with_the_figure_and_the_limit(
    limited_app: ClientFactory, engineer: Actor
) -> None:
    client = limited_app(max_campaign_samples=1_000_000)
    body = {**NOWHERE, "simulations_per_situation": 10, "profile_length_km": 1.0}
    response = client.post(CAMPAIGNS, json=body, headers=engineer.headers)
    problem = refused(response, 422, "campaign too large")
    assert problem["samples"] == 10 * 15 * 20_000 and problem["limit"] == 1_000_000
    assert "10 simulated customers × 15 situations × 1 km / 0.05 m" in problem["detail"]
    assert "3e+06 road samples" in problem["detail"] and "1e+06" in problem["detail"]
    # Just under the limit, the request goes on (to the service's 422 for the region).
    small = {**NOWHERE, "simulations_per_situation": 10, "profile_length_km": 1 / 3}
    assert_problem(client.post(CAMPAIGNS, json=small, headers=engineer.headers), 422, "region")


def test_a_variant_is_held_to_its_parents_size(
    limited_app: ClientFactory, app: FastAPI, settings: Settings, engineer: Actor
) -> None:
    parent = _tiny_campaign(app, settings, engineer.id)
    samples = math.ceil(2 * N_SITUATIONS * 200 / 0.05)
    client = limited_app(max_campaign_samples=samples - 1)
    response = client.post(
        f"{CAMPAIGNS}/{parent}/variants",
        json={"vehicle_overrides": {"tyre_stiffness_factor": 1.25}},
        headers=engineer.headers,
    )
    assert refused(response, 422, "campaign too large")["samples"] == samples


# -- pagination ---------------------------------------------------------------------------------
def _paged_routes(app: FastAPI) -> list[str]:
    """GET routes taking a `Page` (the ``PageDep`` of `roadload_service.api.deps`)."""
    return sorted(
        {
            route.path
            for route in iter_routes(app)
            if route.method == "GET"
            and route.endpoint is not None
            and Page in get_type_hints(route.endpoint).values()
        }
    )


def test_every_list_endpoint_caps_its_page(
    limited_app: ClientFactory, app: FastAPI, engineer: Actor, admin: Actor
) -> None:
    client = limited_app(pagination_max_limit=7)
    paths = _paged_routes(app)
    # The lists of the API as of this test; a new one is found by the dependency walk above.
    assert len(paths) >= 9, paths
    for path in paths:
        url = path.replace("{region_id}", "1")
        at_cap = client.get(url, params={"limit": 7}, headers=admin.headers)
        assert at_cap.status_code == 200, (url, at_cap.text)
        assert at_cap.json()["limit"] == 7 and len(at_cap.json()["items"]) <= 7
        body = refused(
            client.get(url, params={"limit": 8}, headers=admin.headers), 422, "at most 7"
        )
        assert body["errors"][0]["loc"] == "query.limit"


def _upload(client: StrictClient, actor: Actor, content: bytes) -> Any:
    files = {"file": ("drive.csv", content, "text/csv")}
    meta = json.dumps({"region": "A", "road_type": "city"})
    return client.post(
        "/api/v1/measurements", files=files, data={"metadata": meta}, headers=actor.headers
    )


def _files(settings: Settings) -> list[str]:
    root = settings.data_dir / "measurements"
    return sorted(p.name for p in root.iterdir()) if root.is_dir() else []


def test_samples_and_channels_per_measurement_are_422_and_store_nothing(
    limited_app: ClientFactory, settings: Settings, engineer: Actor
) -> None:
    rows = "\n".join(f"{k / 100:.2f},{50 + k % 3},{k % 7}" for k in range(40))
    content = f"time_s,speed_kmh,travel_mm\n{rows}\n".encode()
    before = _files(settings)
    few_samples = limited_app(max_measurement_samples=39)
    problem = refused(_upload(few_samples, engineer, content), 422, "40 samples")
    assert problem["samples"] == 40 and problem["limit"] == 39
    few_channels = limited_app(max_measurement_channels=1)
    problem = refused(_upload(few_channels, engineer, content), 422, "2 channels")
    assert problem["channels"] == 2 and problem["limit"] == 1
    assert _files(settings) == before  # neither file was kept
    # At the limits the same recording is taken.
    exact = limited_app(max_measurement_samples=40, max_measurement_channels=2)
    assert _upload(exact, engineer, content).status_code == 201
