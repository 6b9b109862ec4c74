"""Request dependencies of the HTTP layer: the database session, settings, paging.

Views declare what they need with the ``Annotated`` aliases (``SessionDep``, ``SettingsDep``,
``PageDep``). Who makes the request (``CurrentUser``, ``Reader``, ``Writer``, ``Admin``) is the
auth domain's: `roadload_service.auth.deps` (this layer imports no domain package).
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, TypeVar

from fastapi import Depends, Query, Request
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from roadload_service.api.errors import ProblemError
from roadload_service.settings import Settings

SESSION_COOKIE = "roadload_session"
"""Name of the HttpOnly cookie carrying a browser-session token."""

CSRF_HEADER = "X-CSRF-Token"
"""Header a cookie-authenticated state-changing request must carry."""

API_KEY_HEADER = "X-API-Key"

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
"""Methods that change nothing: a read-only session, no CSRF header needed."""


async def get_app_settings(request: Request) -> Settings:
    # Async, like every dependency here that does no I/O: FastAPI runs a sync one in the
    # thread pool, a hand-off that costs about a millisecond on a small VM (see get_session).
    """Return the settings the app was created with."""
    settings: Settings = request.app.state.settings
    return settings


async def get_session(request: Request) -> AsyncIterator[Session]:
    """Yield one session per request, rolled back if the request fails.

    Service code commits its own unit of work; whatever was not committed is rolled back when
    the session closes, so a failed request leaves no partial change. GET and HEAD requests get
    a read-only session (on SQLite its transactions do not take the write lock; see db.py).

    An async dependency on purpose: a sync one costs two hand-offs to the thread pool per
    request (enter and exit), about a millisecond each on a small VM, for work that does no
    I/O. Creating a session touches no database; closing one rolls back an open transaction,
    which on SQLite is a local call of microseconds but on a server database a round trip, so
    only that case goes to a thread.
    """
    safe = request.method in SAFE_METHODS
    factory = request.app.state.read_sessionmaker if safe else request.app.state.sessionmaker
    session: Session = factory()
    try:
        yield session
    finally:  # closing rolls back whatever was not committed
        await _close(session)


async def _close(session: Session) -> None:
    bind = session.get_bind()
    if session.in_transaction() and bind.dialect.name != "sqlite":
        await run_in_threadpool(session.close)
    else:
        session.close()


SessionDep = Annotated[Session, Depends(get_session)]
SettingsDep = Annotated[Settings, Depends(get_app_settings)]


@dataclass(frozen=True)
class Page:
    """A page of a list: at most `limit` items from position `offset`."""

    limit: int
    offset: int


async def page_params(
    settings: SettingsDep,
    limit: Annotated[int, Query(ge=1, description="Items per page.")] = 50,
    offset: Annotated[int, Query(ge=0, description="Items to skip.")] = 0,
) -> Page:
    """Return the page asked for; a limit above ``settings.pagination_max_limit`` is a 422."""
    if limit > settings.pagination_max_limit:
        raise ProblemError(
            422,
            f"query.limit: must be at most {settings.pagination_max_limit}",
            title="Validation failed",
            errors=[
                {
                    "field": "limit",
                    "message": f"must be at most {settings.pagination_max_limit}",
                    "loc": "query.limit",
                    "msg": f"must be at most {settings.pagination_max_limit}",
                    "type": "less_than_equal",
                }
            ],
        )
    return Page(limit=limit, offset=offset)


PageDep = Annotated[Page, Depends(page_params)]

OwnerFilter = Annotated[int | None, Query(description="Owner's user id.")]
"""A list's ``owner`` query parameter: only the rows this user owns."""

T = TypeVar("T")


def paginated(items: Sequence[T], total: int, page: Page) -> dict[str, Any]:
    """Return the list body ``{"items", "total", "limit", "offset"}``."""
    return {"items": list(items), "total": total, "limit": page.limit, "offset": page.offset}
