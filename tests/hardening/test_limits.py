"""Resource limits: each refusal has its status, its problem+json detail and its headers.

Each test builds an app with only the limit it exercises lowered (`limited_app`); the requests
that should get past a limit are chosen to stop right after it (an unknown region is a 422 of
the campaign service), so no campaign is run and no worker is needed.
"""

from __future__ import annotations

import hashlib
import json
import math
import secrets
import threading
import time
import uuid
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any, get_type_hints

import pytest
from fastapi import FastAPI
from sqlalchemy import Engine, select, update
from sqlalchemy.orm import Session

from roadload import N_SITUATIONS
from roadload_service.api.deps import Page
from roadload_service.api.limits import (
    ACTIVE_JOBS_RETRY_AFTER_S,
    TokenBucket,
    campaign_samples,
    purge_idle_buckets,
    username_key,
)
from roadload_service.api.models import RateBucket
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
