"""Request rates checked by the views (token buckets), and the HTTP layer's 429 problem.

The domain's own limits build on it: active jobs per user in `roadload_service.jobs.limits`,
the sizes of a campaign and its comparisons in `roadload_service.campaigns.limits` (this layer
imports no domain package).

All the limits are read from `roadload_service.settings.Settings` (``ROADLOAD_*`` variables)
and each refusal is a problem+json response naming the limit:

* sign-in attempts per client address and per user name, and job submissions per user, as
  token buckets: 429 with ``Retry-After``;
* queued or running jobs per user (`roadload_service.jobs.limits`): 429 with ``Retry-After``;
* the simulated road samples of a campaign (customers × situations × profile length ÷ spatial
  step), of one of its profiles (profile length ÷ spatial step) and the size of its bootstrap
  (replicates × virtual customers), in `roadload_service.campaigns.limits`: 422 with the
  computed figure, the limit and its setting;
* comparisons, computed synchronously by the API, count against the submission rate and,
  while they compute, as one active job each (`roadload_service.campaigns.limits.comparison_slot`
  with this module's `ComputingComparisons`).

The upload size (413) and page size (422) limits live where those bodies and queries are
read: `roadload_service.measurements.views` and `roadload_service.api.deps.page_params`.

Notes
-----
The token buckets are rows of the database (``rate_buckets``), so every API process on one
database (uvicorn workers, replicas on several machines) draws from the same buckets and the
limits hold as configured however many processes serve. Taking a token is one short write
transaction (`TokenBucket.take`). The active-job count is read from the database too and holds
across processes, up to the few submissions that race between the count and the commit.
"""

from __future__ import annotations

import hashlib
import math
import threading
import time
import unicodedata
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Any

from fastapi import FastAPI, Request
from sqlalchemy import select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from roadload_service.api.errors import ProblemError
from roadload_service.api.models import RateBucket
from roadload_service.db import delete_older_than
from roadload_service.settings import Settings

FULL_AFTER = timedelta(minutes=1)
"""A bucket untouched this long is full again whatever its rate (it holds a minute's tokens and
refills a minute's worth a minute): its row says nothing a missing row would not, and
`purge_idle_buckets` deletes it."""

MAX_KEY_LENGTH = 128
"""Width of ``rate_buckets.key``; longer keys are stored as their SHA-256."""


def _row_key(key: str) -> str:
    if len(key) <= MAX_KEY_LENGTH:
        return key
    return "sha256:" + hashlib.sha256(key.encode()).hexdigest()


def _insert_missing(session: Session, keys: list[str], tokens: float, stamp: datetime) -> None:
    # INSERT ... ON CONFLICT DO NOTHING, so the SELECT ... FOR UPDATE that follows always finds
    # (and locks) a row: locking a missing row locks nothing, and two first requests of one key
    # would both insert. Both dialects spell it the same way; the construct is per dialect.
    dialect = session.get_bind().dialect.name
    insert = postgresql.insert if dialect == "postgresql" else sqlite.insert
    statement = insert(RateBucket).values(
        [{"key": key, "tokens": tokens, "updated_at": stamp} for key in keys]
    )
    session.execute(statement.on_conflict_do_nothing(index_elements=["key"]))


class TokenBucket:
    """Token buckets kept in the database, one row per key, shared by all API processes.

    ``per_minute`` requests a minute, bursts up to that many: a key's bucket starts full with
    ``per_minute`` tokens and refills continuously at ``per_minute / 60`` tokens a second; a
    request takes one token or is refused. Refused requests take nothing, so a client that
    backs off as told gets through.

    Parameters
    ----------
    name : str
        Prefix of this limiter's keys in ``rate_buckets`` (``"login"``, ``"submit"``).
    per_minute : int
        Sustained rate and burst size; 0 disables the limit (and its database work).
    clock : callable, optional
        Wall-clock time in seconds since the epoch (tests pass a fake one). Wall clock, not
        monotonic: the buckets are shared by processes on several machines.

    Notes
    -----
    `take` is one short write transaction: insert the missing rows, lock the rows (``SELECT
    ... FOR UPDATE`` on PostgreSQL, in key order so two takes of overlapping keys cannot
    deadlock; on SQLite the transaction's ``BEGIN IMMEDIATE`` already serialises writers),
    compute, update, commit. Clocks of different machines may disagree a little: the elapsed
    time is never taken negative and ``updated_at`` never moves back, so a machine whose clock
    lags refills nothing until it catches up rather than handing out extra tokens.
    """

    def __init__(self, name: str, per_minute: int, clock: Callable[[], float] = time.time) -> None:
        self.name = name
        self.per_minute = per_minute
        self._capacity = float(per_minute)
        self._rate_per_s = per_minute / 60.0
        self._clock = clock

    def take(self, session: Session, *keys: str) -> dict[str, float]:
        """Take a token from each of ``keys``' buckets, from all of them or from none.

        Parameters
        ----------
        session : Session
            A session with no transaction open (the caller's reads committed): the take is a
            transaction of its own, committed here, so the row locks are held only for it.
        *keys : str
            Whose buckets, e.g. ``"ip:10.0.0.7"`` and ``"user:<hash>"``.

        Returns
        -------
        dict
            Empty when the request may proceed; otherwise, for each key whose bucket is empty,
            the seconds until a token is back (and no bucket gave a token).

        Raises
        ------
        RuntimeError
            If ``session`` is inside a transaction (a programming error: on SQLite the write
            would have to wait on a read snapshot, and a rollback here would undo the caller's
            work).
        """
        if self.per_minute <= 0 or not keys:
            return {}
        if session.in_transaction():
            raise RuntimeError("TokenBucket.take needs a session with no transaction open")
        now = self._clock()
        stamp = datetime.fromtimestamp(now, UTC)
        by_row = {_row_key(f"{self.name}:{key}"): key for key in keys}
        ordered = sorted(by_row)
        try:
            _insert_missing(session, ordered, self._capacity, stamp)
            rows = session.execute(
                select(RateBucket.key, RateBucket.tokens, RateBucket.updated_at)
                .where(RateBucket.key.in_(ordered))
                .order_by(RateBucket.key)
                .with_for_update()
            ).all()
            available: dict[str, tuple[float, datetime]] = {}
            refused: dict[str, float] = {}
            for row_key, tokens, then in rows:
                elapsed_s = max(0.0, (stamp - then).total_seconds())
                tokens = min(self._capacity, tokens + elapsed_s * self._rate_per_s)
                available[row_key] = (tokens, max(stamp, then))
                if tokens < 1.0:
                    refused[by_row[row_key]] = (1.0 - tokens) / self._rate_per_s
            if not refused:
                for row_key, (tokens, when) in available.items():
                    session.execute(
                        update(RateBucket)
                        .where(RateBucket.key == row_key)
                        .values(tokens=tokens - 1.0, updated_at=when)
                        .execution_options(synchronize_session=False)
                    )
            session.commit()
        except BaseException:
            session.rollback()
            raise
        return refused


def purge_idle_buckets(session: Session, now: datetime | None = None) -> int:
    """Delete the buckets untouched for `FULL_AFTER` (full again); return how many.

    A missing row is a full bucket, so this changes no limit; it keeps the table from growing
    with every address and user name ever seen. The caller commits.
    """
    cutoff = (now if now is not None else datetime.now(UTC)) - FULL_AFTER
    return delete_older_than(session, RateBucket.updated_at, cutoff)


class ComputingComparisons:
    """Comparisons this API process is computing now, per user (thread-safe).

    A comparison is computed in the request and stored when done, so no job row says it is
    running; while it computes it counts as one of its owner's active jobs
    (`roadload_service.campaigns.limits.comparison_slot`). The count is this process's: with
    several API processes a user's comparisons computing in the others are not seen (each
    process still holds them to the limit, and every comparison takes a token of the shared
    submission bucket).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._by_user: Counter[int] = Counter()

    def count(self, user_id: int) -> int:
        """Return how many comparisons of ``user_id`` are computing in this process."""
        with self._lock:
            return self._by_user[user_id]

    def try_add(self, user_id: int, others: int, limit: int) -> int | None:
        """Count one more for ``user_id`` unless ``others`` + theirs reach ``limit``.

        Returns None when added; otherwise the active total that refused it.
        """
        with self._lock:
            active = others + self._by_user[user_id]
            if active >= limit:
                return active
            self._by_user[user_id] += 1
            return None

    def remove(self, user_id: int) -> None:
        """Count one fewer for ``user_id``."""
        with self._lock:
            self._by_user[user_id] -= 1
            if self._by_user[user_id] <= 0:
                del self._by_user[user_id]


@dataclass
class Limiters:
    """The limiters of one app (``app.state.limiters``).

    The buckets' state is in the database; `ComputingComparisons` is this process's.
    """

    login: TokenBucket
    submit: TokenBucket
    comparisons: ComputingComparisons = field(default_factory=ComputingComparisons)


def install_limits(app: FastAPI, settings: Settings) -> None:
    """Create the rate limiters of ``app`` from ``settings``."""
    app.state.limiters = Limiters(
        login=TokenBucket("login", settings.login_rate_per_minute),
        submit=TokenBucket("submit", settings.submit_rate_per_minute),
    )


def limiters(request: Request) -> Limiters:
    """Return the app's limiters (`install_limits`)."""
    limiters: Limiters = request.app.state.limiters
    return limiters


def too_many(detail: str, retry_after_s: float, **extra: Any) -> ProblemError:
    """Return a 429 problem with ``Retry-After`` (whole seconds, at least 1) and ``extra``."""
    seconds = max(1, math.ceil(retry_after_s))
    return ProblemError(
        429,
        f"{detail}; retry in {seconds} s",
        headers={"Retry-After": str(seconds)},
        retry_after_s=seconds,
        **extra,
    )


def client_address(request: Request) -> str:
    """Return the client's address: the connection's peer, unless the peer is a named proxy.

    ``request.client`` is the peer; uvicorn replaces it with the ``X-Forwarded-For`` client
    only when the peer is one of the proxies named by ``--forwarded-allow-ips`` (`roadload
    api`, `roadload serve`; none by default, `roadload_cli.service_commands.proxy_options`),
    so a client cannot choose the address its sign-in attempts count against.
    """
    return request.client.host if request.client is not None else "unknown"


def username_key(username: str) -> str:
    """Return the bucket key of a sign-in user name: normalised, then hashed.

    NFKC and case folding make ``Alice``, ``ALICE`` and ``Ａｌｉｃｅ`` one bucket, so spelling
    variants do not multiply a guesser's rate (at worst two accounts differing only by case
    share a bucket). The hash keeps whatever was typed out of the table and bounds its length.
    """
    normalised = unicodedata.normalize("NFKC", username).strip().casefold()
    return "user:" + hashlib.sha256(normalised.encode()).hexdigest()


def check_login_rate(session: Session, request: Request, username: str) -> None:
    """Count a sign-in attempt against the client address's and the user name's buckets.

    Every attempt counts, right or wrong: the point is to slow down password guessing, and
    whether a guess was right is known only after the (deliberately slow) hash check. The
    address's bucket slows one client guessing many passwords; the user name's bucket slows
    many clients (a botnet, rotating addresses) guessing one account's password, to
    ``login_rate_per_minute`` guesses a minute in all. An attempt refused by either bucket
    takes a token from neither: it checks no password.

    The user name's bucket lets anyone who knows a user name keep that user from signing in
    with a password (429) while they keep sending attempts. That is the price of a per-account
    limit; it is kept small: the bucket refills continuously, so the user gets in within a
    minute after the attempts stop (no lock-out that lasts, and no unlock an attacker could
    time), the attacker must keep spending their own requests (each address also limited), and
    sessions already open, bearer tokens and API keys keep working. The alternative, an
    account locked until an admin acts, would turn the same run into a lasting denial of
    service.

    Parameters
    ----------
    session : Session
        The request's session, with no transaction open (see `TokenBucket.take`).
    request : Request
        Supplies the client address (`client_address`) and the app's limiters.
    username : str
        The user name tried, as sent.

    Raises
    ------
    ProblemError
        429 with ``Retry-After`` when the address or the user name exceeded
        ``login_rate_per_minute``.
    """
    limiter = limiters(request).login
    address = client_address(request)
    ip_key, user_key = f"ip:{address}", username_key(username)
    refused = limiter.take(session, ip_key, user_key)
    if not refused:
        return
    if ip_key in refused:
        raise too_many(
            f"too many sign-in attempts from {address}: the limit is {limiter.per_minute} a minute",
            max(refused.values()),
            limit=limiter.per_minute,
        )
    raise too_many(
        "too many sign-in attempts for this user name, from any address: the limit is "
        f"{limiter.per_minute} a minute per user name",
        refused[user_key],
        limit=limiter.per_minute,
    )


def check_submit_rate(request: Request, user_id: int, session: Session | None = None) -> None:
    """Count a job submission against the user's bucket.

    Parameters
    ----------
    request : Request
        Supplies the app's limiters (and its session factory when ``session`` is None).
    user_id : int
        Whose bucket.
    session : Session, optional
        The request's session, with no transaction open. Without it a session of its own is
        used; the request's session must then hold no transaction either, as on SQLite that
        one would hold the write lock this one waits for.

    Raises
    ------
    ProblemError
        429 with ``Retry-After`` when the user exceeded ``submit_rate_per_minute``.
    """
    limiter = limiters(request).submit
    if limiter.per_minute <= 0:
        return
    key = f"user:{user_id}"
    if session is not None:
        refused = limiter.take(session, key)
    else:
        with request.app.state.sessionmaker() as own:
            refused = limiter.take(own, key)
    if refused:
        raise too_many(
            f"too many job submissions: the limit is {limiter.per_minute} a minute per user "
            "(ROADLOAD_SUBMIT_RATE_PER_MINUTE; campaigns, variants, estimations and comparisons "
            "count)",
            refused[key],
            limit=limiter.per_minute,
            setting="ROADLOAD_SUBMIT_RATE_PER_MINUTE",
        )
