"""Test helpers that play a broker losing messages, on either transport's real storage.

The storage is the one `roadload_service.jobs.broker` reads (kombu's ``kombu_message`` table,
Redis lists): the helpers delete what the probe would find, as a broker that lost a message.
"""

from __future__ import annotations

import json
from typing import Any

from sqlalchemy import create_engine, text

from roadload_service.jobs.broker import REDIS_PRIORITY_SEP, REDIS_PRIORITY_STEPS
from roadload_service.jobs.queue import QUEUE
from roadload_service.settings import Settings


def _task_id(raw: str | bytes) -> str | None:
    doc: Any = json.loads(raw)
    return str(doc.get("headers", {}).get("id")) if isinstance(doc, dict) else None


def delete_messages(settings: Settings, task_ids: set[str] | None = None) -> int:
    """Delete the waiting messages of ``task_ids`` (None: all) from ``QUEUE``; return how many."""
    url = settings.broker_url
    if url.startswith("sqla+"):
        engine = create_engine(url.removeprefix("sqla+"))
        try:
            with engine.begin() as conn:
                rows = conn.execute(
                    text(
                        "SELECT m.id, m.payload FROM kombu_message m JOIN kombu_queue q"
                        " ON q.id = m.queue_id WHERE q.name = :q AND m.visible"
                    ),
                    {"q": QUEUE},
                ).all()
                ids = [i for i, p in rows if task_ids is None or _task_id(p) in task_ids]
                for i in ids:
                    conn.execute(text("DELETE FROM kombu_message WHERE id = :i"), {"i": i})
                return len(ids)
        finally:
            engine.dispose()
    import redis

    client = redis.Redis.from_url(url)
    try:
        count = 0
        for step in REDIS_PRIORITY_STEPS:
            key = f"{QUEUE}{REDIS_PRIORITY_SEP}{step}" if step else QUEUE
            for raw in client.lrange(key, 0, -1):
                if task_ids is None or _task_id(raw) in task_ids:
                    count += int(client.lrem(key, 1, raw))
        return count
    finally:
        client.close()
