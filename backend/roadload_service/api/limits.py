"""Resource limits checked by the views: request rates, active jobs, campaign size.

The limits are read from `roadload_service.settings.Settings` (``ROADLOAD_*`` variables) and
each refusal is a problem+json response naming the limit:

* sign-in attempts per client address and campaign submissions per user, as token buckets:
  429 with ``Retry-After``;
* queued or running jobs per user: 429 with ``Retry-After``;
* the simulated road samples of a campaign (customers × situations × profile length ÷ spatial
  step): 422 with the computed figure and the limit.

The upload size (413) and page size (422) limits live where those bodies and queries are
read: `roadload_service.measurements.views` and `roadload_service.api.deps.page_params`.

Notes
-----
The token buckets live in the memory of one API process. ``roadload serve`` and ``roadload
api`` run one process, so the limits hold as configured; with N API replicas behind a load
balancer each replica keeps its own buckets and a client may get up to N times the rate. The
active-job count is read from the database and holds across replicas, up to the few
submissions that race between the count and the commit.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from fastapi import FastAPI, Request
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from roadload import N_SITUATIONS, CampaignSettings
from roadload_service.api.errors import ProblemError
from roadload_service.jobs.models import Job, JobStatus
from roadload_service.settings import Settings

ACTIVE_JOBS_RETRY_AFTER_S = 30
"""``Retry-After`` of a refusal for too many active jobs: how long a job takes to finish is not
known at submission, so clients are told to come back after a typical chunk's time."""

MAX_TRACKED_KEYS = 10_000
"""Buckets kept per limiter before the idle (full) ones are dropped, so a stream of requests
from ever new addresses cannot grow the process's memory without bound."""

_ACTIVE = (JobStatus.QUEUED.value, JobStatus.RUNNING.value)


class TokenBucket:
    """Token buckets, one per key: ``per_minute`` requests a minute, bursts up to that many.

    A key's bucket starts full with ``per_minute`` tokens and refills continuously at
    ``per_minute / 60`` tokens a second; a request takes one token or is refused. Refused
    requests take nothing, so a client that backs off as told gets through.

    Parameters
    ----------
    per_minute : int
        Sustained rate and burst size; 0 disables the limit.
    clock : callable, optional
        Monotonic time in seconds (tests pass a fake one).
    """

    def __init__(self, per_minute: int, clock: Callable[[], float] = time.monotonic) -> None:
        self.per_minute = per_minute
        self._capacity = float(per_minute)
        self._rate_per_s = per_minute / 60.0
        self._clock = clock
        # key -> (tokens, time of that count); one lock, as sync views run in a thread pool.
        self._buckets: dict[str, tuple[float, float]] = {}
        self._lock = threading.Lock()

    def take(self, key: str) -> float:
        """Take a token from ``key``'s bucket.

        Parameters
        ----------
        key : str
            Whose bucket, e.g. ``"ip:10.0.0.7"`` or ``"user:12"``.

        Returns
        -------
        float
            0 when the request may proceed; otherwise the seconds until a token is back.
        """
        if self.per_minute <= 0:
            return 0.0
        now = self._clock()
        with self._lock:
            tokens, then = self._buckets.get(key, (self._capacity, now))
            tokens = min(self._capacity, tokens + (now - then) * self._rate_per_s)
            if tokens >= 1.0:
                self._buckets[key] = (tokens - 1.0, now)
                if len(self._buckets) > MAX_TRACKED_KEYS:
                    self._forget_full(now)
                return 0.0
            self._buckets[key] = (tokens, now)
            return (1.0 - tokens) / self._rate_per_s

    def _forget_full(self, now: float) -> None:
        # A bucket that has refilled completely is indistinguishable from a new one.
        full_after_s = self._capacity / self._rate_per_s
        self._buckets = {
            key: (tokens, then)
            for key, (tokens, then) in self._buckets.items()
            if now - then < full_after_s
        }


@dataclass
class Limiters:
    """The rate limiters of one app (``app.state.limiters``)."""

    login: TokenBucket
    submit: TokenBucket


def install_limits(app: FastAPI, settings: Settings) -> None:
    """Create the rate limiters of ``app`` from ``settings``."""
    app.state.limiters = Limiters(
        login=TokenBucket(settings.login_rate_per_minute),
        submit=TokenBucket(settings.submit_rate_per_minute),
    )


def _limiters(request: Request) -> Limiters:
    limiters: Limiters = request.app.state.limiters
    return limiters


def _too_many(detail: str, retry_after_s: float, **extra: Any) -> ProblemError:
    seconds = max(1, math.ceil(retry_after_s))
    return ProblemError(
        429,
        f"{detail}; retry in {seconds} s",
        headers={"Retry-After": str(seconds)},
        retry_after_s=seconds,
        **extra,
    )


def client_address(request: Request) -> str:
    """Return the client's address (the proxy's view of it when uvicorn trusts the proxy)."""
    return request.client.host if request.client is not None else "unknown"


def check_login_rate(request: Request) -> None:
    """Count a sign-in attempt against the client address's bucket.

    Every attempt counts, right or wrong: the point is to slow down password guessing, and
    whether a guess was right is known only after the (deliberately slow) hash check.

    Raises
    ------
    ProblemError
        429 with ``Retry-After`` when the address exceeded ``login_rate_per_minute``.
    """
    limiter = _limiters(request).login
    address = client_address(request)
    wait_s = limiter.take(f"ip:{address}")
    if wait_s > 0:
        raise _too_many(
            f"too many sign-in attempts from {address}: the limit is {limiter.per_minute} a minute",
            wait_s,
            limit=limiter.per_minute,
        )


def check_submit_rate(request: Request, user_id: int) -> None:
    """Count a job submission against the user's bucket.

    Raises
    ------
    ProblemError
        429 with ``Retry-After`` when the user exceeded ``submit_rate_per_minute``.
    """
    limiter = _limiters(request).submit
    wait_s = limiter.take(f"user:{user_id}")
    if wait_s > 0:
        raise _too_many(
            f"too many job submissions: the limit is {limiter.per_minute} a minute per user",
            wait_s,
            limit=limiter.per_minute,
        )


def active_jobs(session: Session, user_id: int) -> int:
    """Return how many of ``user_id``'s jobs are queued or running."""
    query = select(func.count()).select_from(Job)
    count = session.scalar(query.where(Job.owner_id == user_id, Job.status.in_(_ACTIVE)))
    return int(count or 0)


def check_active_jobs(session: Session, settings: Settings, user_id: int) -> None:
    """Refuse a new job while the user has ``max_active_jobs_per_user`` queued or running.

    Raises
    ------
    ProblemError
        429 with ``Retry-After`` (`ACTIVE_JOBS_RETRY_AFTER_S`).
    """
    limit = settings.max_active_jobs_per_user
    active = active_jobs(session, user_id)
    if active >= limit:
        raise _too_many(
            f"you have {active} queued or running jobs and the limit is {limit}: wait for one "
            "to finish or cancel one",
            ACTIVE_JOBS_RETRY_AFTER_S,
            limit=limit,
            active=active,
        )


def campaign_samples(settings_overrides: Mapping[str, Any]) -> int | None:
    """Return the road samples a campaign simulates: N × situations × L / Δx.

    Parameters
    ----------
    settings_overrides : mapping
        Campaign settings by canonical name, as submitted; the others take their defaults.

    Returns
    -------
    int or None
        None when the settings are invalid: the campaign service reports those with the
        library's own message.

    Notes
    -----
    Each of the N simulated customers drives all situations on a profile of length L sampled
    every Δx, and the quarter car and the rainflow count visit every sample, so the workers'
    time is proportional to this figure. The population's size M adds a cost proportional to
    M × situations only (and is capped on its own by ``max_virtual_customers``).
    """
    try:
        resolved = CampaignSettings.from_dict(dict(settings_overrides))
    except (ValueError, TypeError):
        return None
    n = resolved.simulations_per_situation
    length_m = resolved.profile_length_km * 1000.0
    step_m = resolved.spatial_step_m
    if not (step_m > 0 and math.isfinite(length_m) and length_m > 0):
        return None
    return math.ceil(n * N_SITUATIONS * (length_m / step_m))


def check_campaign_size(settings: Settings, settings_overrides: Mapping[str, Any]) -> None:
    """Refuse a campaign whose `campaign_samples` exceed ``max_campaign_samples``.

    Raises
    ------
    ProblemError
        422 whose detail gives the computed size, how it was computed and the limit.
    """
    samples = campaign_samples(settings_overrides)
    limit = settings.max_campaign_samples
    if samples is None or samples <= limit:
        return
    resolved = CampaignSettings.from_dict(dict(settings_overrides))
    raise ProblemError(
        422,
        f"campaign too large: {resolved.simulations_per_situation} simulated customers × "
        f"{N_SITUATIONS} situations × {resolved.profile_length_km:g} km / "
        f"{resolved.spatial_step_m:g} m = {samples:.3g} road samples, above the limit of "
        f"{limit:.3g} on this service",
        title="Campaign too large",
        samples=samples,
        limit=limit,
    )


def check_submission(
    request: Request,
    session: Session,
    settings: Settings,
    user_id: int,
    settings_overrides: Mapping[str, Any],
) -> None:
    """Run the checks of a job submission: size, rate, then active jobs.

    An invalid request is refused before it takes a token from the user's bucket.

    The read transaction of the count is ended before returning, so the service's writes
    start a transaction of their own (a read snapshot held into a write is what SQLite refuses
    when a worker committed in between).

    Raises
    ------
    ProblemError
        429 (rate, active jobs) or 422 (size).
    """
    check_campaign_size(settings, settings_overrides)
    check_submit_rate(request, user_id)
    try:
        check_active_jobs(session, settings, user_id)
    finally:
        session.commit()
