"""What a worker process keeps: its database engine, and the reaper and sweeper runs.

Separate from the Celery app (`roadload_worker.app`, which calls it from its process hooks and
reaper thread) and from the tasks (`roadload_worker.tasks`, which import the app to register
themselves), so the three import in one direction: tasks → app → runtime.
"""

from __future__ import annotations

import os
import threading

from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

# The job kinds the reaper walks register themselves on import.
import roadload_service.campaigns.scheduled
import roadload_service.estimations.scheduled
import roadload_service.schedules.scheduled
import roadload_service.studies.scheduled  # noqa: F401
from roadload_service.db import create_db_engine, session_factory
from roadload_service.jobs.kinds import reap
from roadload_service.settings import get_settings

_lock = threading.Lock()
_engine: tuple[int, Engine, sessionmaker[Session]] | None = None


def sessions() -> sessionmaker[Session]:
    """Return this process's session factory (one engine per process, made after the fork)."""
    global _engine
    with _lock:
        if _engine is None or _engine[0] != os.getpid():
            engine = create_db_engine(get_settings())
            _engine = (os.getpid(), engine, session_factory(engine))
        return _engine[2]


def forget_inherited_engine() -> None:
    """Drop, without closing, an engine inherited through fork.

    Closing the parent's pooled connections from a child would end the parent's sessions too
    (the sockets are shared); ``dispose(close=False)`` just lets go of them, as SQLAlchemy's
    guide on multiprocessing recommends.
    """
    global _engine
    with _lock:
        if _engine is not None and _engine[0] != os.getpid():
            _engine[1].dispose(close=False)
            _engine = None


def reap_now(stale_after_s: float) -> dict[str, int]:
    """Run the reaper once over every registered job kind (campaigns, estimations, ...)."""
    return reap(sessions(), get_settings(), stale_after_s=stale_after_s)


def sweep_now(min_age_s: float) -> dict[str, int]:
    """Delete files no row names, older than ``min_age_s``."""
    from roadload_service.sweeper import sweep_orphans

    return sweep_orphans(sessions(), get_settings(), min_age_s=min_age_s)
