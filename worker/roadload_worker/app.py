"""The Celery application of the roadload workers.

Start a worker with ``celery -A roadload_worker.app worker`` (``roadload worker`` and
``roadload serve`` do the same); it reads the service settings from the ``ROADLOAD_*``
environment (database, broker, data directory).

Delivery guarantees (ARCHITECTURE.md, Jobs): late acknowledgement and, on Redis,
reject-on-worker-lost, so a message whose pool process dies is redelivered (on the embedded SQL
transport the reaper re-sends it instead, see below); prefetch 1, so a busy process never sits
on queued chunks; soft and hard time limits; an attempt limit counted in the database. A reaper
thread in every worker's main process reconciles the database with the broker at start and
every ``ROADLOAD_REAPER_INTERVAL_S`` seconds (no separate beat process is needed; several
workers reaping at once is safe, every send being claimed by a conditional update first).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from typing import Any

from celery import Celery, signals
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from roadload_service.jobs.queue import QUEUE, TASK_ROUTES, broker_transport_options
from roadload_service.settings import get_settings
from roadload_worker import runtime

log = logging.getLogger(__name__)


class WorkerSettings(BaseSettings):
    """Worker tuning, from ``ROADLOAD_*`` environment variables.

    Attributes
    ----------
    task_soft_time_limit_s : float
        A task still running after this gets ``SoftTimeLimitExceeded`` (the campaign fails
        with a message saying so), s.
    task_time_limit_s : float
        Hard limit: the pool process is killed, s. Redis's visibility timeout is twice this.
    reaper_interval_s : float
        Period of the reaper thread, s; 0 disables it.
    reaper_stale_s : float
        A task whose last send or heartbeat is older than this counts as dead, s.
    embedded_nice : int
        CPU niceness added to a worker on the embedded (SQLite) broker, so the API and
        dashboard on the same machine stay responsive while a campaign runs.
    sweep_interval_s : float
        How often the reaper thread also deletes files no row names (`roadload_service.sweeper`),
        s; 0 disables it.
    sweep_min_age_s : float
        Only such files older than this are deleted, s.
    embedded_poll_interval_s : float
        How often a worker on the embedded broker looks for a message when its queue was
        empty, s. Every chunk hand-off waits up to this long; each look is one short
        transaction on the broker's SQLite file.
    """

    model_config = SettingsConfigDict(env_prefix="ROADLOAD_", extra="ignore")

    task_soft_time_limit_s: float = Field(default=3600.0, gt=0)
    task_time_limit_s: float = Field(default=3660.0, gt=0)
    reaper_interval_s: float = Field(default=60.0, ge=0)
    reaper_stale_s: float = Field(default=120.0, gt=0)
    embedded_nice: int = Field(default=5, ge=0, le=19)
    embedded_poll_interval_s: float = Field(default=0.05, gt=0, le=10)
    sweep_interval_s: float = Field(default=600.0, ge=0)
    sweep_min_age_s: float = Field(default=3600.0, ge=0)


worker_settings = WorkerSettings()
_settings = get_settings()
_embedded = _settings.broker_url.startswith("sqla+")

celery_app = Celery("roadload", broker=_settings.broker_url)
celery_app.conf.update(
    # The Job rows are the status; Celery keeps no results.
    task_ignore_result=True,
    result_backend=None,
    task_default_queue=QUEUE,
    task_routes=TASK_ROUTES,
    task_acks_late=True,
    # Requeue the message of a pool process that died (Redis). Not on kombu's SQL transport:
    # there the requeue is written from the pool's result-handler thread into the session the
    # consumer is polling with, which breaks the consumer ("session is in 'prepared' state")
    # and stalls the worker; the message is acknowledged instead and the reaper re-sends the
    # chunk once its heartbeat is stale (ARCHITECTURE.md: the reaper covers this broker).
    task_reject_on_worker_lost=not _embedded,
    worker_prefetch_multiplier=1,
    # After a pool process dies, the pool waits this long for a result that will never come
    # before it raises WorkerLostError and frees the slot (default 10 s); meanwhile the slot
    # takes no new task. Our results travel through the database, not the pipe.
    worker_lost_wait=2.0,
    task_soft_time_limit=worker_settings.task_soft_time_limit_s,
    task_time_limit=worker_settings.task_time_limit_s,
    broker_transport_options=broker_transport_options(
        _settings.broker_url, 2 * worker_settings.task_time_limit_s
    ),
    broker_connection_retry_on_startup=True,
    task_serializer="json",
    accept_content=["json"],
    worker_hijack_root_logger=False,
    include=["roadload_worker.tasks"],
)

if _embedded:
    # kombu's SQL transport polls its table, by default every second, which adds up to a
    # second to every hand-off (chunk → chunk, chunk → aggregation): measured, 0.2 s cost
    # about 180 ms per chunk and 0.02 s about 60 ms. Its transport options go to
    # create_engine, so the interval cannot travel there: set it on the transport class.
    from kombu.transport import sqlalchemy as _kombu_sql

    _kombu_sql.Transport.polling_interval = worker_settings.embedded_poll_interval_s


# -- process hooks ------------------------------------------------------------------------------
def _on_worker_init(**_: Any) -> None:
    """Prepare the main process before the pool forks (children inherit all of it)."""
    from roadload import DEFAULT_VEHICLE, CampaignSettings, limit_math_threads, warm_up_kernels
    from roadload_service.metrics import start_worker_exporter

    limit_math_threads()
    # Before the pool forks: its processes must inherit the metrics' multiprocess mode.
    start_worker_exporter(_settings)
    # Loaded here, once: forked pool processes inherit the machine code.
    warm_up_kernels(DEFAULT_VEHICLE, CampaignSettings())
    if _embedded and worker_settings.embedded_nice:
        os.nice(worker_settings.embedded_nice)


def _on_worker_process_init(**_: Any) -> None:
    """Set up one pool process: one BLAS thread, no database connection of the parent."""
    from roadload import limit_math_threads

    limit_math_threads()
    runtime.forget_inherited_engine()


_reaper_stop = threading.Event()


def _reaper_loop() -> None:
    last_sweep = float("-inf")
    while not _reaper_stop.is_set():
        try:
            runtime.reap_now(worker_settings.reaper_stale_s)
        except Exception:  # a database hiccup must not kill the reaper for good
            log.exception("reaper run failed")
        interval = worker_settings.sweep_interval_s
        if interval > 0 and time.monotonic() - last_sweep >= interval:
            last_sweep = time.monotonic()
            try:
                runtime.sweep_now(worker_settings.sweep_min_age_s)
            except Exception:
                log.exception("sweeper run failed")
        if _reaper_stop.wait(worker_settings.reaper_interval_s):
            return


def _on_worker_ready(**_: Any) -> None:
    """Start the reaper thread: one run now (worker start), then periodically."""
    if worker_settings.reaper_interval_s <= 0:
        return
    threading.Thread(target=_reaper_loop, name="roadload-reaper", daemon=True).start()


def _on_worker_shutdown(**_: Any) -> None:
    _reaper_stop.set()


# Connected by call rather than by decorator: Celery ships no type information, and an untyped
# decorator would erase these functions' signatures for the type checker.
signals.worker_init.connect(_on_worker_init, weak=False)
signals.worker_process_init.connect(_on_worker_process_init, weak=False)
signals.worker_ready.connect(_on_worker_ready, weak=False)
signals.worker_shutdown.connect(_on_worker_shutdown, weak=False)
