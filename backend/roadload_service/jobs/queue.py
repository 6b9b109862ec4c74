"""Sending tasks to the workers by name, from any process (API, CLI, reaper).

The producer is a bare Celery instance that knows the broker and the routes, nothing of the
worker's code: ARCHITECTURE.md has the API enqueue by name and never import `roadload_worker`.
"""

from __future__ import annotations

import threading
from typing import Any

from celery import Celery

from roadload_service.settings import Settings

QUEUE = "roadload"
"""The one queue of roadload's tasks (the worker consumes it; the reaper is not a queued task
in normal operation, it runs on a timer inside each worker)."""

TASK_CHUNK = "roadload.campaign.chunk"
TASK_AGGREGATE = "roadload.campaign.aggregate"
TASK_REAP = "roadload.jobs.reap"
TASK_ESTIMATION = "roadload.estimation.run"
TASK_STUDY_CHUNK = "roadload.study.chunk"
TASK_STUDY_AGGREGATE = "roadload.study.aggregate"
TASK_SCHEDULE = "roadload.schedule.run"

TASK_ROUTES: dict[str, dict[str, str]] = {"roadload.*": {"queue": QUEUE}}
"""Routes shared by the producer and the worker app, so both agree on the queue."""

_producers: dict[str, Celery] = {}
_lock = threading.Lock()


def broker_transport_options(broker_url: str, visibility_timeout_s: float) -> dict[str, Any]:
    """Return the transport options of ``broker_url``.

    Redis redelivers an unacknowledged message after ``visibility_timeout``; it must exceed the
    longest task, or a running chunk would be handed to a second worker (acks_late).
    """
    if broker_url.startswith(("redis://", "rediss://")):
        return {"visibility_timeout": int(visibility_timeout_s)}
    return {}


def producer(settings: Settings) -> Celery:
    """Return the producer-only Celery app of ``settings.broker_url`` (one per URL)."""
    url = settings.broker_url
    with _lock:
        app = _producers.get(url)
        if app is None:
            app = Celery("roadload-producer", broker=url, set_as_current=False)
            app.conf.update(
                task_routes=TASK_ROUTES,
                task_default_queue=QUEUE,
                broker_connection_retry_on_startup=True,
                # A producer never waits for results: the database holds the status.
                task_ignore_result=True,
            )
            _producers[url] = app
    return app


def send_task(settings: Settings, name: str, *args: Any, task_id: str | None = None) -> str:
    """Send task ``name`` with positional ``args`` to the broker of ``settings``.

    Parameters
    ----------
    settings : Settings
        Supplies the broker URL.
    name : str
        A registered task name, e.g. ``"roadload.campaign.chunk"``.
    *args : Any
        JSON-serialisable arguments (ids).
    task_id : str, optional
        The message's task id, chosen and recorded by the caller before the send (the reaper
        looks for it in the broker); default: a new one.

    Returns
    -------
    str
        The Celery task id.
    """
    result = producer(settings).send_task(name, args=list(args), queue=QUEUE, task_id=task_id)
    return str(result.id)
