"""Resource limits: each refusal has its status, its problem+json detail and its headers.

Each test builds an app with only the limit it exercises lowered (`limited_app`); the requests
that should get past a limit are chosen to stop right after it (an unknown region is a 422 of
the campaign service), so no campaign is run and no worker is needed.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import math
import secrets
import socket
import threading
import time
import tracemalloc
import types
import uuid
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, get_type_hints

import httpx
import numpy as np
import pytest
from fastapi import FastAPI
from sqlalchemy import Engine, select, update
from sqlalchemy.orm import Session

from roadload import N_SITUATIONS, bootstrap_quantile, bootstrap_work, streamed_bootstrap_plan
from roadload_service.api.bodies import ANONYMOUS_SETTING, BodyLimitMiddleware
from roadload_service.api.deps import Page
from roadload_service.api.limits import TokenBucket, purge_idle_buckets, username_key
from roadload_service.api.models import RateBucket
from roadload_service.app import iter_routes
from roadload_service.auth.deps import authenticate
from roadload_service.campaigns import comparisons
from roadload_service.campaigns import service as campaigns
from roadload_service.campaigns.limits import campaign_samples, surveyed_customers
from roadload_service.jobs.limits import ACTIVE_JOBS_RETRY_AFTER_S
from roadload_service.jobs.models import Job, JobKind, JobStatus
from roadload_service.settings import Settings
from tests.asyncio_support import run_coroutine
from tests.e2e.conftest import api_process, free_port, seeded_embedded_env, wait_api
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
        self.now = time.time()

    def __call__(self) -> float:
        return self.now


def _bucket(per_minute: int, clock: FakeClock | None = None) -> TokenBucket:
    # A limiter name of its own per test: the database (and so every bucket) is shared.
    name = f"t{uuid.uuid4().hex[:10]}"
    return TokenBucket(name, per_minute, clock=clock) if clock else TokenBucket(name, per_minute)


def test_bucket_allows_a_burst_then_refills_at_the_rate(engine: Engine) -> None:
    clock = FakeClock()
    bucket = _bucket(6, clock)  # one token every 10 s
    with Session(engine) as session:

        def take(key: str = "a") -> float:
            return bucket.take(session, key).get(key, 0.0)

        assert [take() for _ in range(6)] == [0.0] * 6
        assert take() == pytest.approx(10.0)
        clock.now += 4.0
        assert take() == pytest.approx(6.0)  # refused requests take nothing
        clock.now += 6.0
        assert take() == 0.0
        assert take() > 0
        assert take("b") == 0.0  # buckets are per key
        clock.now += 3600.0  # a long pause refills to the burst size, no further
        assert [take() for _ in range(6)] == [0.0] * 6
        assert take() > 0


def test_bucket_of_rate_zero_never_refuses_nor_writes(engine: Engine) -> None:
    bucket = _bucket(0)
    with Session(engine) as session:
        assert all(bucket.take(session, "a") == {} for _ in range(1000))
        assert (
            session.scalar(select(RateBucket).where(RateBucket.key.startswith(bucket.name))) is None
        )


def test_buckets_are_taken_all_or_nothing(engine: Engine) -> None:
    clock = FakeClock()
    bucket = _bucket(2, clock)
    with Session(engine) as session:
        assert bucket.take(session, "full", "empty") == {}
        assert bucket.take(session, "empty") == {}
        # "empty" is out: the request is refused and "full" keeps its token.
        assert list(bucket.take(session, "full", "empty")) == ["empty"]
        assert bucket.take(session, "full") == {}
        assert set(bucket.take(session, "full", "empty")) == {"full", "empty"}


def test_a_lagging_clock_hands_out_no_extra_tokens(engine: Engine) -> None:
    # Two API machines whose clocks disagree by a minute share a bucket.
    ahead, behind = FakeClock(), FakeClock()
    behind.now = ahead.now - 60.0
    on_ahead, on_behind = _bucket(3, ahead), _bucket(3, behind)
    on_behind.name = on_ahead.name
    with Session(engine) as session:
        assert [on_ahead.take(session, "k") for _ in range(3)] == [{}] * 3
        assert on_behind.take(session, "k")  # its clock says "a minute earlier": no refill
        behind.now += 30.0
        assert on_behind.take(session, "k")  # still before the last take: none yet
        ahead.now += 20.0  # the last take was 20 s ago: one token back, not more
        assert on_ahead.take(session, "k") == {}
        assert on_ahead.take(session, "k")


def test_concurrent_takes_of_one_bucket_grant_exactly_its_tokens(engine: Engine) -> None:
    clock = FakeClock()  # frozen: no refill while the threads run
    bucket = _bucket(10, clock)
    granted: list[bool] = []
    lock = threading.Lock()

    def client() -> None:
        with Session(engine) as session:
            for _ in range(5):
                ok = bucket.take(session, "shared") == {}
                with lock:
                    granted.append(ok)

    threads = [threading.Thread(target=client) for _ in range(6)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len(granted) == 30 and sum(granted) == 10


def test_take_refuses_to_run_inside_an_open_transaction(engine: Engine) -> None:
    with Session(engine) as session:
        session.execute(select(1))
        with pytest.raises(RuntimeError, match="no transaction open"):
            _bucket(5).take(session, "a")


def test_idle_buckets_are_purged_and_long_keys_hashed(engine: Engine) -> None:
    clock = FakeClock()
    bucket = _bucket(5, clock)
    long_key = "x" * 500
    hashed = "sha256:" + hashlib.sha256(f"{bucket.name}:{long_key}".encode()).hexdigest()
    recent = f"{bucket.name}:recent"
    with Session(engine) as session:
        bucket.take(session, long_key)
        clock.now += 30.0
        bucket.take(session, "recent")
        ours = select(RateBucket.key).where(RateBucket.key.in_([hashed, recent]))
        assert set(session.scalars(ours)) == {hashed, recent}
        session.commit()
        # 75 s after the first take: that bucket is full again, the other one is not.
        purge_idle_buckets(session, datetime.fromtimestamp(clock.now + 45.0, UTC))
        session.commit()
        assert set(session.scalars(ours)) == {recent}


def test_user_names_are_normalised_before_they_are_hashed() -> None:
    assert username_key("Alice") == username_key(" ALICE ") == username_key("Ａｌｉｃｅ")
    assert username_key("alice") != username_key("bob")
    assert "alice" not in username_key("alice")


# -- sign-in rate -------------------------------------------------------------------------------
def _address() -> str:
    """A client address of the test's own: the database's buckets outlive a test's app."""
    return f"10.{secrets.randbelow(250)}.{secrets.randbelow(250)}.{secrets.randbelow(250)}"


def _freeze_login_clock(client: StrictClient, clock: FakeClock) -> None:
    """Give the client's app a login limiter on ``clock`` (same name and rate: same buckets).

    Retry-After is then exact however long the password hashing took.
    """
    limiters = client.app.state.limiters  # type: ignore[attr-defined]
    limiters.login = TokenBucket("login", limiters.login.per_minute, clock=clock)


def test_login_rate_is_429_with_retry_after(limited_app: ClientFactory, engineer: Actor) -> None:
    client = limited_app(client_address=_address(), login_rate_per_minute=3)
    _freeze_login_clock(client, FakeClock())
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


def test_login_bucket_is_shared_by_api_processes(
    limited_app: ClientFactory, engineer: Actor, other_engineer: Actor
) -> None:
    # Two apps on one database: two API processes (or machines) behind a load balancer.
    address = _address()
    first = limited_app(client_address=address, login_rate_per_minute=4)
    second = limited_app(client_address=address, login_rate_per_minute=4)
    assert first.app is not second.app
    users = [engineer, other_engineer]  # two users: the address's bucket runs out first
    for i, client in enumerate([first, second, first, second]):
        form = {"username": users[i % 2].user.username, "password": "wrong"}
        assert_problem(client.post("/api/v1/auth/token", data=form), 401)
    for client in (first, second):
        form = {"username": engineer.user.username, "password": PASSWORD}
        body = refused(client.post("/api/v1/auth/token", data=form), 429, f"from {address}")
        assert body["limit"] == 4


def test_login_is_limited_per_user_name_from_any_address(
    limited_app: ClientFactory, app: FastAPI, engineer: Actor, other_engineer: Actor
) -> None:
    clock = FakeClock()
    clients = [limited_app(client_address=_address(), login_rate_per_minute=3) for _ in range(5)]
    for client in clients:
        _freeze_login_clock(client, clock)  # one clock for all: the refill is not waited for
    name = engineer.user.username
    for client in clients[:3]:  # a guessing run spread over addresses
        wrong = {"username": name, "password": "guess"}
        assert_problem(client.post("/api/v1/auth/token", data=wrong), 401)
    # A fourth address, a spelling variant of the name, a forged X-Forwarded-For (not trusted:
    # only uvicorn's --forwarded-allow-ips proxies set the client address): all refused.
    attempts = [
        (clients[3], {"username": name, "password": PASSWORD}, {}),
        (clients[4], {"username": name.upper(), "password": "guess"}, {}),
        (clients[4], {"username": name, "password": "guess"}, {"X-Forwarded-For": _address()}),
    ]
    for client, form, headers in attempts:
        response = client.post("/api/v1/auth/token", data=form, headers=headers)
        body = refused(response, 429, "for this user name, from any address")
        assert body["limit"] == 3 and retry_after(response) == 20
        assert name not in body["detail"]
    # The addresses themselves are not used up: another user signs in from one of them.
    other = {"username": other_engineer.user.username, "password": PASSWORD}
    assert clients[3].post("/api/v1/auth/session", json=other).status_code == 200
    # No lasting lock-out: the bucket refills, and the user signs in once the run stops.
    clock.now += 20.0
    good = {"username": name, "password": PASSWORD}
    assert clients[4].post("/api/v1/auth/token", data=good).status_code == 200
    refused(clients[4].post("/api/v1/auth/token", data=good), 429, "for this user name")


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
    # Another app (another API process) on the database draws from the same bucket.
    elsewhere = limited_app(submit_rate_per_minute=2)
    # Retry-After exact however long the requests took (a loaded machine refilled 3 s of it).
    clock = FakeClock()
    for each in (client, elsewhere):
        each.app.state.limiters.submit = TokenBucket("submit", 2, clock=clock)  # type: ignore[attr-defined]
    assert_problem(client.post(CAMPAIGNS, json=NOWHERE, headers=engineer.headers), 422)
    assert_problem(elsewhere.post(CAMPAIGNS, json=NOWHERE, headers=engineer.headers), 422)
    response = client.post(CAMPAIGNS, json=NOWHERE, headers=engineer.headers)
    body = refused(response, 429, "too many job submissions")
    assert body["limit"] == 2
    assert retry_after(response) == 30
    # A variant is a submission too.
    variant = client.post(f"{CAMPAIGNS}/{parent}/variants", json={}, headers=engineer.headers)
    refused(variant, 429, "too many job submissions")
    # Another user has a bucket of their own.
    assert_problem(client.post(CAMPAIGNS, json=NOWHERE, headers=other_engineer.headers), 422)
    # An estimation is a submission too, counted in the same bucket by any process.
    estimation = {"measurement_id": 987654321}
    response = elsewhere.post("/api/v1/estimations", json=estimation, headers=engineer.headers)
    refused(response, 429, "too many job submissions")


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
def _takes_page(target: Any, depth: int = 0) -> bool:
    """Whether ``target`` takes a `Page`, itself or through a class dependency it takes.

    A list route takes the ``PageDep`` directly or a bundle of dependencies (a dataclass such as
    ``auth.contexts.Listing``) that holds it; three levels cover every bundle of the API.
    """
    hints = get_type_hints(target).values()
    if Page in hints:
        return True
    return depth < 3 and any(
        isinstance(hint, type) and _takes_page(hint, depth + 1)
        for hint in hints
        if getattr(hint, "__module__", "").startswith("roadload_service")
    )


def _paged_routes(app: FastAPI) -> list[str]:
    """GET routes taking a `Page` (the ``PageDep`` of `roadload_service.api.deps`)."""
    return sorted(
        {
            route.path
            for route in iter_routes(app)
            if route.method == "GET" and route.endpoint is not None and _takes_page(route.endpoint)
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


# -- memory: one profile, the bootstrap -------------------------------------------------------
def test_one_long_profile_is_422_though_the_campaign_is_small(
    limited_app: ClientFactory, settings: Settings, engineer: Actor
) -> None:
    # The case: N = 1, L = 33 000 km passes the campaign-size rule (1 × 15 × 6.6·10⁸
    # is under 10¹⁰) but is one profile of 6.6·10⁸ samples, 5 GB as float64.
    client = limited_app()
    body = {**NOWHERE, "simulations_per_situation": 1, "profile_length_km": 33_000.0}
    assert (campaign_samples(body) or 0) <= settings.max_campaign_samples
    problem = refused(client.post(CAMPAIGNS, json=body, headers=engineer.headers), 422)
    assert problem["title"] == "Road profile too long"
    assert problem["samples"] == 660_000_000 and problem["limit"] == settings.max_profile_samples
    assert problem["setting"] == "ROADLOAD_MAX_PROFILE_SAMPLES"
    assert "33000 km / 0.05 m = 6.6e+08 samples per profile" in problem["detail"]
    assert "ROADLOAD_MAX_PROFILE_SAMPLES" in problem["detail"]
    # At the limit (200 km at 0.05 m) the request goes on, to the service's 422 for the region.
    at_limit = {**body, "profile_length_km": 200.0}
    assert_problem(client.post(CAMPAIGNS, json=at_limit, headers=engineer.headers), 422, "region")
    # k roads per situation are generated one by one, L / k each: 400 km over 2 roads is two
    # roads at the limit (the service's 422 for the region), over 1 road it is refused.
    split = {**body, "profile_length_km": 400.0, "roads_per_situation": 2}
    assert_problem(client.post(CAMPAIGNS, json=split, headers=engineer.headers), 422, "region")
    whole = {**split, "roads_per_situation": 1}
    problem = refused(client.post(CAMPAIGNS, json=whole, headers=engineer.headers), 422)
    assert problem["samples"] == 8_000_000
    split3 = {**split, "profile_length_km": 660.0, "roads_per_situation": 3}
    problem = refused(client.post(CAMPAIGNS, json=split3, headers=engineer.headers), 422)
    assert problem["samples"] == 4_400_000
    assert "660 km / 3 roads / 0.05 m = 4.4e+06 samples per profile" in problem["detail"]


def test_a_variant_is_held_to_the_profile_limit_in_force(
    limited_app: ClientFactory, app: FastAPI, settings: Settings, engineer: Actor
) -> None:
    parent = _tiny_campaign(app, settings, engineer.id)
    client = limited_app(max_profile_samples=math.ceil(200 / 0.05) - 1)
    response = client.post(f"{CAMPAIGNS}/{parent}/variants", json={}, headers=engineer.headers)
    assert refused(response, 422, "road profile too long")["samples"] == 4000


def test_a_bootstrap_above_replicates_times_customers_is_422(
    limited_app: ClientFactory, settings: Settings, engineer: Actor
) -> None:
    # 10⁵ replicates of 10⁵ customers: customer by customer a plan of 80 GB of int64; drawn
    # as ranks it still sums 10⁵ × N histograms of 1024 bins, above the default at N = 4.
    client = limited_app()
    body = {
        **NOWHERE,
        "simulations_per_situation": 4,
        "bootstrap_replicates": 100_000,
        "virtual_customers": 100_000,
    }
    problem = refused(client.post(CAMPAIGNS, json=body, headers=engineer.headers), 422)
    assert problem["title"] == "Bootstrap too large"
    work = bootstrap_work(4, 100_000, 100_000)
    assert not work.exact and work.evaluations == 4 * (100_000 + 100_000 * 1024)
    assert problem["draws"] == work.evaluations
    assert problem["limit"] == settings.max_bootstrap_draws
    assert problem["setting"] == "ROADLOAD_MAX_BOOTSTRAP_DRAWS"
    assert work.description in problem["detail"]
    # Customer by customer, the limit counts replicates × customers: lowered to 20 × 10⁵,
    # 20 replicates go on (the region is unknown: the service's 422) and 21 are refused.
    lowered = limited_app(max_bootstrap_draws=20 * 100_000)
    small = {**body, "bootstrap_replicates": 20}
    assert_problem(lowered.post(CAMPAIGNS, json=small, headers=engineer.headers), 422, "region")
    over = {**body, "bootstrap_replicates": 21}
    problem = refused(lowered.post(CAMPAIGNS, json=over, headers=engineer.headers), 422)
    assert "21 replicates × 100000 virtual customers = 2.1e+06" in problem["detail"]


def test_a_bootstrap_of_the_surveyed_population_is_held_to_the_limit(
    limited_app: ClientFactory, app: FastAPI, settings: Settings, engineer: Actor
) -> None:
    # No virtual_customers: the campaign simulates its dataset's surveyed customers.
    with app.state.sessionmaker() as session:
        surveyed = surveyed_customers(session, "A")
        assert surveyed is not None and surveyed == surveyed_customers(session, region_id=1)
    body = {**TINY, "region": "A"}
    del body["virtual_customers"]
    client = limited_app(max_bootstrap_draws=20 * surveyed - 1)
    problem = refused(client.post(CAMPAIGNS, json=body, headers=engineer.headers), 422)
    assert problem["draws"] == 20 * surveyed
    assert f"20 replicates × {surveyed} virtual customers" in problem["detail"]
    # A variant: its parent's resolved population (50 customers × 20 replicates).
    parent = _tiny_campaign(app, settings, engineer.id)
    lowered = limited_app(max_bootstrap_draws=999)
    response = lowered.post(f"{CAMPAIGNS}/{parent}/variants", json={}, headers=engineer.headers)
    assert refused(response, 422, "bootstrap too large")["draws"] == 1000


def test_the_bootstrap_holds_one_block_of_its_plan() -> None:
    # 20 000 replicates of 1 000 customers: the whole plan is 160 MB of int64, built in the
    # worker and again by the API for every comparison before the plan was streamed.
    n, m, b = 4, 1000, 20_000
    rng = np.random.default_rng(1)
    damage = rng.lognormal(size=(n, N_SITUATIONS))
    usage = rng.dirichlet(np.ones(N_SITUATIONS), size=m)
    index = rng.integers(0, n, size=m)

    def peak_of(replicates: int) -> int:
        plan = streamed_bootstrap_plan(5, n, m, replicates)
        tracemalloc.start()
        try:
            values = bootstrap_quantile(damage, index, usage, 1e4, 0.99, plan)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert values.shape == (replicates,) and np.isfinite(values).all()
        return peak

    small, peak = peak_of(b // 5), peak_of(b)
    whole_plan = b * (n + m) * 8
    # A block's temporaries (indices, gathered damage, the quantile's copy), not the plan:
    # five times the replicates take no more memory.
    assert peak < 100_000_000, f"peak {peak / 1e6:.0f} MB, the whole plan {whole_plan / 1e6:.0f} MB"
    assert peak < 1.2 * small, (peak, small)
    record("bootstrap peak memory, 2·10⁷ resampled customers", peak / 1e6, unit="MB", combine="max")


# -- comparisons: rate and active jobs --------------------------------------------------------
COMPARISONS = "/api/v1/comparisons"
NO_CAMPAIGN: dict[str, Any] = {"campaign_ids": [987654321], "reference_campaign_id": 987654321}
"""Passes the limits, then fails in the comparison service: no such campaign (422)."""


def test_comparisons_count_against_the_submit_rate(
    limited_app: ClientFactory, engineer: Actor
) -> None:
    client = limited_app(submit_rate_per_minute=2)
    elsewhere = limited_app(submit_rate_per_minute=2)
    clock = FakeClock()  # Retry-After exact however long the requests took
    for each in (client, elsewhere):
        each.app.state.limiters.submit = TokenBucket("submit", 2, clock=clock)  # type: ignore[attr-defined]
    assert_problem(client.post(COMPARISONS, json=NO_CAMPAIGN, headers=engineer.headers), 422)
    assert_problem(elsewhere.post(CAMPAIGNS, json=NOWHERE, headers=engineer.headers), 422)
    response = client.post(COMPARISONS, json=NO_CAMPAIGN, headers=engineer.headers)
    problem = refused(response, 429, "too many job submissions")
    assert problem["limit"] == 2 and problem["setting"] == "ROADLOAD_SUBMIT_RATE_PER_MINUTE"
    assert retry_after(response) == 30
    refused(elsewhere.post(CAMPAIGNS, json=NOWHERE, headers=engineer.headers), 429)


def test_a_comparison_computing_counts_as_an_active_job(
    limited_app: ClientFactory,
    engine: Engine,
    engineer: Actor,
    other_engineer: Actor,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    client = limited_app(max_active_jobs_per_user=2)
    computing = client.app.state.limiters.comparisons  # type: ignore[attr-defined]
    seen: list[int] = []
    real = comparisons.create_comparison

    def observed(*args: Any, **kwargs: Any) -> Any:
        seen.append(computing.count(kwargs["owner_id"]))
        return real(*args, **kwargs)

    monkeypatch.setattr(comparisons, "create_comparison", observed)
    assert_problem(client.post(COMPARISONS, json=NO_CAMPAIGN, headers=engineer.headers), 422)
    assert seen == [1] and computing.count(engineer.id) == 0  # counted while it computed
    [job] = _add_jobs(engine, engineer.id, [JobStatus.QUEUED])
    assert computing.try_add(engineer.id, 0, 10) is None  # another comparison of theirs
    for path, body in ((CAMPAIGNS, NOWHERE), (COMPARISONS, NO_CAMPAIGN)):
        response = client.post(path, json=body, headers=engineer.headers)
        problem = refused(response, 429, "2 queued or running jobs and the limit is 2")
        assert problem["active"] == 2 and problem["setting"] == "ROADLOAD_MAX_ACTIVE_JOBS_PER_USER"
        assert retry_after(response) == ACTIVE_JOBS_RETRY_AFTER_S
    assert_problem(client.post(COMPARISONS, json=NO_CAMPAIGN, headers=other_engineer.headers), 422)
    computing.remove(engineer.id)
    assert_problem(client.post(COMPARISONS, json=NO_CAMPAIGN, headers=engineer.headers), 422)
    with Session(engine) as session:
        session.execute(update(Job).where(Job.id == job).values(status="succeeded"))
        session.commit()


# -- request bodies: anonymous, large, concurrent ---------------------------------------------
def test_anonymous_bodies_above_the_bound_are_413_before_they_are_read(
    limited_app: ClientFactory, settings: Settings
) -> None:
    client = limited_app()
    limit = settings.max_anonymous_body_bytes
    big = json.dumps({"username": "x", "password": "y" * limit}).encode()
    for path in ("/api/v1/auth/session", CAMPAIGNS, "/api/v1/measurements", "/no/such/route"):
        response = client.post(path, content=big, headers={"Content-Type": "application/json"})
        problem = refused(response, 413, "without credentials")
        assert problem["limit"] == limit and problem["setting"] == ANONYMOUS_SETTING

    def chunks() -> Iterator[bytes]:  # no Content-Length: counted as it arrives
        yield b'{"username": "x", "password": "'
        for _ in range(limit // 4096 + 1):
            yield b"y" * 4096
        yield b'"}'

    as_json = {"Content-Type": "application/json"}
    response = client.post("/api/v1/auth/session", content=chunks(), headers=as_json)
    refused(response, 413, "without credentials")
    # A small anonymous body is read and answered as before.
    assert_problem(client.post(CAMPAIGNS, json=NOWHERE), 401)
    form = {"username": "nobody-" + uuid.uuid4().hex[:8], "password": "wrong"}
    assert_problem(client.post("/api/v1/auth/token", data=form), 401)


def test_authenticated_large_bodies_keep_todays_limits(
    limited_app: ClientFactory, engineer: Actor
) -> None:
    client = limited_app(large_body_bytes=1024)
    padding = {"name": "x" * 200_000}  # 200 kB: above the anonymous and the large bounds
    response = client.post(CAMPAIGNS, json={**NOWHERE, **padding}, headers=engineer.headers)
    assert_problem(response, 422)  # read and validated (the name is too long), not refused
    forged = {"Authorization": "Bearer not-a-token"}
    refused(client.post(CAMPAIGNS, json={**NOWHERE, **padding}, headers=forged), 401)
    refused(client.post(CAMPAIGNS, json=NOWHERE, headers=forged), 401)  # small: as before


class _Downstream:
    """An ASGI app that reads the body, then (for a large one) waits for ``release``."""

    def __init__(self) -> None:
        self.entered = asyncio.Event()
        self.release = asyncio.Event()
        self.read = 0

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        self.entered.set()
        read = 0
        while True:
            message = await receive()
            read += len(message.get("body", b""))
            if not message.get("more_body"):
                break
        self.read += read
        if read > 1024:
            await self.release.wait()
        await send({"type": "http.response.start", "status": 204, "headers": []})
        await send({"type": "http.response.body", "body": b""})


def _asgi_request(
    middleware: Any, app_state: Any, headers: dict[str, str], body_size: int
) -> Callable[[], Any]:
    received: list[int] = []

    async def receive() -> dict[str, Any]:
        received.append(1)
        return {"type": "http.request", "body": b"x" * body_size, "more_body": False}

    sent: list[dict[str, Any]] = []

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    scope = {
        "type": "http",
        "method": "POST",
        "path": "/api/v1/regions",
        "raw_path": b"/api/v1/regions",
        "query_string": b"",
        "headers": [(k.lower().encode(), v.encode()) for k, v in headers.items()]
        + [(b"content-length", str(body_size).encode())],
        "app": app_state,
    }

    async def run() -> tuple[int, dict[str, Any], int]:
        await middleware(scope, receive, send)
        status = sent[0]["status"]
        body = json.loads(b"".join(m.get("body", b"") for m in sent[1:]) or b"{}")
        answer = {k.decode(): v.decode() for k, v in sent[0]["headers"]} | body
        return status, answer, len(received)

    return run


def test_large_requests_are_capped_per_process_and_forged_ones_never_read(
    app: FastAPI, settings: Settings, engineer: Actor
) -> None:
    limited = settings.model_copy(update={"max_concurrent_large_requests": 1})
    state = types.SimpleNamespace(
        state=types.SimpleNamespace(settings=limited, read_sessionmaker=app.state.read_sessionmaker)
    )

    async def scenario() -> None:
        downstream = _Downstream()
        middleware = BodyLimitMiddleware(downstream, authenticate=authenticate)
        size = limited.large_body_bytes + 1
        first = asyncio.ensure_future(_asgi_request(middleware, state, engineer.headers, size)())
        await asyncio.wait_for(downstream.entered.wait(), 30)
        # One large body is being read: the next is refused before its body is read.
        status, answer, reads = await _asgi_request(middleware, state, engineer.headers, size)()
        assert (status, reads) == (503, 0), answer
        assert answer["retry-after"] == "2" and answer["limit"] == 1
        assert answer["setting"] == "ROADLOAD_MAX_CONCURRENT_LARGE_REQUESTS"
        refusals.append("POST (ASGI) 503 concurrent large requests")
        # Small bodies are not held back; forged credentials on a large one: 401, unread.
        assert (await _asgi_request(middleware, state, engineer.headers, 10)())[0] == 204
        forged = {"Authorization": "Bearer forged"}
        status, answer, reads = await _asgi_request(middleware, state, forged, size)()
        assert (status, reads) == (401, 0), answer
        refusals.append("POST (ASGI) 401 forged credentials, body unread")
        status, answer, reads = await _asgi_request(middleware, state, {}, size)()
        assert (status, reads) == (413, 0) and answer["setting"] == ANONYMOUS_SETTING
        refusals.append("POST (ASGI) 413 anonymous, body unread")
        downstream.release.set()
        assert (await first)[0] == 204 and downstream.read >= size
        assert middleware.large_in_flight == 0
        # The slot is free again.
        assert (await _asgi_request(middleware, state, engineer.headers, size)())[0] == 204

    run_coroutine(scenario())


# -- request bodies over real HTTP ------------------------------------------------------------
HOSTILE_BODY_BYTES = 32 * 2**20


def _rss_bytes(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise AssertionError(f"no VmRSS for process {pid}")


def _hostile_post(port: int, path: str, extra_headers: str = "") -> tuple[int, float, bytes]:
    """POST a 32 MiB JSON body over a raw socket; return status, seconds to it, the answer.

    The body is sent from a thread while the answer is awaited, as a client that streams its
    upload would; the server may answer (and drop the rest) before it is all sent.
    """
    head = (
        f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\n"
        f"Content-Length: {HOSTILE_BODY_BYTES}\r\n{extra_headers}Connection: close\r\n\r\n"
    ).encode()
    chunk = b'{"a": "' + b"x" * (2**20 - 9) + b'"}'
    with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
        began = time.monotonic()
        sock.sendall(head)

        def send_body() -> None:
            try:
                for _ in range(HOSTILE_BODY_BYTES // len(chunk)):
                    sock.sendall(chunk)
            except OSError:  # the server answered and closed: the rest is not wanted
                pass

        sender = threading.Thread(target=send_body, daemon=True)
        sender.start()
        answer = b""
        while b"\r\n\r\n" not in answer:
            data = sock.recv(65536)
            if not data:
                break
            answer += data
        seconds = time.monotonic() - began
        while True:  # the rest of the (small) problem body
            try:
                data = sock.recv(65536)
            except OSError:
                break
            if not data:
                break
            answer += data
        sender.join(timeout=30)
    status = int(answer.split(b" ", 2)[1]) if answer.startswith(b"HTTP/1.1 ") else 0
    return status, seconds, answer


@pytest.mark.slow
def test_anonymous_32_mib_bodies_are_refused_quickly_over_http_without_memory(
    tmp_path: Path,
) -> None:
    # `roadload api` (one process, which is the server) on SQLite; its RSS is read from /proc.
    env = seeded_embedded_env(tmp_path)
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    api = api_process(env, port, tmp_path / "api.log")
    try:
        wait_api(api, base)
        # Warm up the paths a refusal takes (imports, the first database connection).
        for _ in range(3):
            httpx.post(f"{base}/api/v1/regions", json={}, timeout=10)
            httpx.post(
                f"{base}/api/v1/regions", json={}, headers={"Authorization": "Bearer x"}, timeout=10
            )
        before = _rss_bytes(api.process.pid)
        cases = [
            ("/api/v1/regions", "", 413),
            ("/api/v1/auth/session", "", 413),
            ("/api/v1/measurements", "", 413),
            ("/api/v1/regions", "Authorization: Bearer forged\r\n", 401),
            ("/api/v1/campaigns", "X-API-Key: rl_forged\r\n", 401),
        ]
        # Eight at once, twice over: each refused before its body is read.
        with ThreadPoolExecutor(max_workers=8) as pool:
            futures = [
                pool.submit(_hostile_post, port, path, extra)
                for _ in range(2)
                for path, extra, _ in cases
            ]
            health_s = []
            for _ in range(5):
                began = time.monotonic()
                assert httpx.get(f"{base}/healthz", timeout=5).status_code == 200
                health_s.append(time.monotonic() - began)
            answers = [future.result(timeout=120) for future in futures]
        after = _rss_bytes(api.process.pid)
        for (path, _, expected), (status, seconds, answer) in zip(cases * 2, answers, strict=True):
            assert status == expected, (path, answer[:500])
            assert b"application/problem+json" in answer, answer[:500]
            assert seconds < 5.0, (path, seconds)
            if expected == 413:
                assert ANONYMOUS_SETTING.encode() in answer
            refusals.append(f"POST {path} {status} (32 MiB body over HTTP)")
        growth_mb = (after - before) / 2**20
        slowest_ms = 1000 * max(seconds for _, seconds, _ in answers)
        print(
            f"10 hostile 32 MiB bodies: API RSS {before / 2**20:.0f} -> {after / 2**20:.0f} MB, "
            f"slowest refusal {slowest_ms:.0f} ms, /healthz at worst "
            f"{1000 * max(health_s):.0f} ms"
        )
        record("anonymous 32 MiB bodies: API memory growth", growth_mb, unit="MB", combine="max")
        record("anonymous 32 MiB bodies: slowest refusal", slowest_ms, unit="ms", combine="max")
        assert growth_mb < 20, f"the API grew by {growth_mb:.0f} MB"
        assert max(health_s) < 1.0
        assert api.running(), api.tail()
    finally:
        api.stop()
