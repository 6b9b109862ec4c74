"""What kinds of route need besides their own parameters: who asks, and what they answer with.

Every creating route (a campaign, a variant, a comparison, an estimation, a region, a dataset
version) needs the same five things and answers the same way: the new resource's body under
the request's idempotency key, with ``Location`` naming the route that reads it. One
dependency gives them all: `WriterSubmission` for an engineer's submissions,
`AdminSubmission` for an admin's. Every list route reads one page of its service's list for a
reader and answers it the same way: `ReaderListing`.
"""

# No ``from __future__ import annotations``: FastAPI reads the dataclasses' ``__init__``
# annotations as the dependencies they declare, and a class has no module globals to
# resolve strings against.
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import Depends, Request, Response
from pydantic import BaseModel

from roadload_service.api.deps import PageDep, SessionDep, SettingsDep, paginated
from roadload_service.auth.deps import Admin, IdempotencyDep, Reader, Writer


@dataclass(frozen=True)
class Submission:
    """An engineer's (``write``) submission: resolved in this order, so 401/403 come first."""

    principal: Writer
    session: SessionDep
    settings: SettingsDep
    idem: IdempotencyDep
    request: Request

    @property
    def user_id(self) -> int:
        """The submitting user's id (the new resource's owner or actor)."""
        return self.principal.user.id

    def location(self, route: str, **params: int) -> str:
        """Return the path of route ``route`` (by name) with ``params``."""
        return str(self.request.url_for(route, **params).path)

    def respond(self, status: int, out: BaseModel, route: str, **params: int) -> Response:
        """Answer ``status`` with ``out`` and ``Location`` of ``route``, kept for replays."""
        return self.idem.respond(status, out, self.location(route, **params))


@dataclass(frozen=True)
class AdminSubmissionContext(Submission):
    """An admin's submission: the same context, ``admin`` rights required."""

    principal: Admin


@dataclass(frozen=True)
class Listing:
    """A reader's request for one page of a list."""

    principal: Reader
    session: SessionDep
    page: PageDep

    def answer(
        self,
        fetch: Callable[..., tuple[Sequence[Any], int]],
        out: Callable[[Any], Any],
        **filters: object,
    ) -> dict[str, Any]:
        """Return the page ``fetch(session, limit=, offset=, **filters)`` finds, each as ``out``.

        ``fetch`` is a service's list function: the rows of the page and how many match.
        """
        rows, total = fetch(self.session, limit=self.page.limit, offset=self.page.offset, **filters)
        return paginated([out(row) for row in rows], total, self.page)


WriterSubmission = Annotated[Submission, Depends()]
AdminSubmission = Annotated[AdminSubmissionContext, Depends()]
ReaderListing = Annotated[Listing, Depends()]
