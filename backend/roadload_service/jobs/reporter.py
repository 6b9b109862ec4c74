"""The heartbeat, progress and cancel reporter of a running attempt (every job kind).

A worker body reports through one `Reporter`: counted progress (``add``, the campaign's
situations) or a fraction (``set_fraction``, the estimation's stages), beats written at most
every ``interval_s`` from the callbacks and, with `Reporter.beating`, from a thread while a step
without callbacks runs (a filter, an aggregation), and a throttled cancel check.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from roadload_service.db import run_transaction, utcnow
from roadload_service.jobs import service as jobs
from roadload_service.jobs.models import Job
from roadload_service.jobs.units import Attempt, Sessions, UnitModel

log = logging.getLogger(__name__)


class Cancelled(Exception):
    """Raised by `Reporter.check` when the job was cancelled (or finished meanwhile)."""


class Reporter:
    """Throttled heartbeat, progress and cancel checks of one attempt.

    Parameters
    ----------
    sessions : sessionmaker
        Sessions of the application database.
    model : type
        The unit table of the attempt.
    attempt : Attempt
        The counted attempt.
    interval_s : float
        Longest time between beats (a fraction of the reaper's staleness threshold).
    total : int
        Work items of the attempt, for `add`.
    job_progress : bool
        Also write the fraction as the job's progress (a job of one unit).
    """

    def __init__(
        self,
        sessions: Sessions,
        model: UnitModel,
        attempt: Attempt,
        interval_s: float,
        *,
        total: int = 1,
        job_progress: bool = False,
    ) -> None:
        self.sessions = sessions
        self.model = model
        self.attempt = attempt
        self.interval_s = interval_s
        self.total = max(total, 1)
        self.job_progress = job_progress
        self.done = 0
        self.fraction = 0.0
        self._cancel = False
        self._last_beat = time.monotonic()
        self._last_check = time.monotonic()
        # A check per callback would cost a query per few milliseconds for short profiles;
        # half a second keeps "cancelled within one chunk" without the load.
        self._check_every_s = min(0.5, interval_s)

    def add(self, n: int) -> None:
        """Count ``n`` more items done; beat if the interval has passed."""
        self.done += n
        self.fraction = min(1.0, self.done / self.total)
        if time.monotonic() - self._last_beat >= self.interval_s:
            self.beat()

    def set_fraction(self, fraction: float) -> None:
        """Set the fraction done (clipped to [0, 1])."""
        self.fraction = min(1.0, max(0.0, fraction))

    def report(self, fraction: float, *, every_s: float = 1.0) -> None:
        """Set the fraction done and write it if ``every_s`` passed since the last beat.

        For work that advances in a few long steps (a campaign's population stage: seconds
        each at a million customers), where waiting for the next beat of the interval would
        show the bar frozen and then done.
        """
        self.set_fraction(fraction)
        if time.monotonic() - self._last_beat >= min(every_s, self.interval_s):
            self.beat()

    def beat(self) -> None:
        """Write the unit's progress and heartbeat and the job's heartbeat; read the cancel flag."""
        self._last_beat = time.monotonic()
        fraction = self.fraction

        def work(session: Session) -> bool:
            # Writes first: a SQLite transaction that starts by writing waits for the lock. The
            # job row before the unit's, the order of every writer of both.
            jobs.heartbeat(
                session, self.attempt.job_id, progress=fraction if self.job_progress else None
            )
            session.execute(
                update(self.model)
                .where(self.model.id == self.attempt.unit_id)
                .values(progress=fraction, heartbeat_at=utcnow())
                .execution_options(synchronize_session=False)
            )
            return _cancel_wanted(session, self.attempt.job_id)

        self._cancel = run_transaction(self.sessions, work)

    def should_cancel(self) -> bool:
        """Return whether the job was cancelled (read at most every half second)."""
        if self._cancel:
            return True
        if time.monotonic() - self._last_check < self._check_every_s:
            return False
        self._last_check = time.monotonic()
        with self.sessions() as session:
            self._cancel = _cancel_wanted(session, self.attempt.job_id)
        return self._cancel

    def check(self, fraction: float, stage: str = "") -> None:
        """Progress callback: set the fraction, raise `Cancelled` if the job was cancelled."""
        self.set_fraction(fraction)
        if self.should_cancel():
            raise Cancelled(stage)

    @contextmanager
    def beating(self) -> Iterator[Reporter]:
        """Beat from a thread every ``interval_s`` while the block runs."""
        stop = threading.Event()

        def loop() -> None:
            while not stop.wait(self.interval_s):
                try:
                    self.beat()
                except Exception:  # a missed beat is harmless; a dead thread would not be
                    log.exception("heartbeat of job %s failed", self.attempt.job_id)

        thread = threading.Thread(target=loop, name=f"heartbeat-{self.attempt.job_id}", daemon=True)
        thread.start()
        try:
            yield self
        finally:
            stop.set()
            thread.join()


def _cancel_wanted(session: Session, job_id: int) -> bool:
    row = session.execute(
        select(Job.cancel_requested, Job.status).where(Job.id == job_id)
    ).one_or_none()
    return row is None or bool(row[0]) or row[1] in jobs.TERMINAL


def beat_interval(stale_after_s: float) -> float:
    """Return the beat interval of a staleness threshold: five beats within it, at most 5 s."""
    return min(5.0, stale_after_s / 5)
