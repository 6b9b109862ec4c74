"""Which task messages are waiting in the broker: the reaper's "still queued?" probe.

A probe per transport, reading the transport's real storage (kombu 5.x):

* kombu's SQLAlchemy transport (the embedded ``sqla+sqlite`` broker) keeps every message as a
  row of ``kombu_message`` (``payload`` the JSON envelope, ``queue_id`` → ``kombu_queue.name``)
  and marks a delivered one ``visible = false`` instead of deleting it: waiting = visible.
* Redis keeps a queue as a list under the queue's name (``LPUSH`` on send, ``BRPOP`` on
  delivery), one list per priority step (the name itself for step 0, else the name and the
  step joined by `REDIS_PRIORITY_SEP`); a delivered,
  unacknowledged message moves to the ``unacked`` hash. Waiting = in one of the lists; an
  unacknowledged one belongs to a worker (running, or lost with it: the heartbeat decides).

The Celery task id of a message is its envelope's ``headers.id`` (protocol 2; the
``correlation_id`` property carries it too). The ids are chosen before the send and recorded
on the unit, so the reaper can tell its unit's message from the others.
"""

from __future__ import annotations

import json
import logging
import threading
from typing import Any

from sqlalchemy import Engine, create_engine, text
from sqlalchemy.exc import OperationalError, ProgrammingError

from roadload_service.jobs.queue import QUEUE
from roadload_service.settings import Settings

log = logging.getLogger(__name__)

REDIS_PRIORITY_STEPS = (0, 3, 6, 9)
REDIS_PRIORITY_SEP = "\x06\x16"

_engines: dict[str, Engine] = {}
_lock = threading.Lock()


def _task_id(envelope: str | bytes) -> str | None:
    try:
        doc: Any = json.loads(envelope)
    except (ValueError, TypeError):
        return None
    if not isinstance(doc, dict):
        return None
    headers = doc.get("headers") or {}
    value = headers.get("id") if isinstance(headers, dict) else None
    if value is None:
        props = doc.get("properties") or {}
        value = props.get("correlation_id") if isinstance(props, dict) else None
    return str(value) if value is not None else None


def _sql_engine(url: str) -> Engine:
    with _lock:
        engine = _engines.get(url)
        if engine is None:
            engine = create_engine(url, pool_pre_ping=True)
            _engines[url] = engine
        return engine


def _sqlalchemy_waiting(url: str, queue: str) -> set[str]:
    engine = _sql_engine(url.removeprefix("sqla+"))
    try:
        with engine.connect() as conn:
            rows = conn.execute(
                text(
                    "SELECT m.payload FROM kombu_message m JOIN kombu_queue q ON q.id = m.queue_id"
                    " WHERE q.name = :queue AND m.visible"
                ),
                {"queue": queue},
            ).scalars()
            return {tid for tid in map(_task_id, rows) if tid is not None}
    except (OperationalError, ProgrammingError) as exc:
        if "no such table" in str(exc) or "does not exist" in str(exc):
            return set()  # nothing was ever sent through this broker
        raise


def _redis_waiting(url: str, queue: str) -> set[str]:
    import redis

    client = redis.Redis.from_url(url, socket_timeout=5, socket_connect_timeout=5)
    try:
        pipe = client.pipeline(transaction=False)
        for step in REDIS_PRIORITY_STEPS:
            pipe.lrange(f"{queue}{REDIS_PRIORITY_SEP}{step}" if step else queue, 0, -1)
        lists = pipe.execute()
    finally:
        client.close()
    return {tid for items in lists for tid in map(_task_id, items) if tid is not None}


def waiting_task_ids(settings: Settings, queue: str = QUEUE) -> set[str] | None:
    """Return the task ids of the messages waiting in ``queue`` of the settings' broker.

    Returns
    -------
    set of str or None
        None when the broker cannot be looked at (an unknown transport, or it is unreachable):
        the reaper then judges a sent unit by the age of its send alone.
    """
    url = settings.broker_url
    try:
        if url.startswith("sqla+"):
            return _sqlalchemy_waiting(url, queue)
        if url.startswith(("redis://", "rediss://")):
            return _redis_waiting(url, queue)
    except Exception as exc:  # any failure to look is "unknown", never "lost"
        log.warning("broker probe failed (%s: %s); judging sends by their age", type(exc), exc)
        return None
    return None
