"""What the HTTP views of every job kind share: the errors → problems mapping, the 202 answer.

A job kind's views (campaigns, estimations; next: studies, schedules) differ in their bodies
and their read sides, not in how a submission is answered or how the kind's service errors
read over HTTP. This module knows only the HTTP layer and the job protocol's own errors: it
imports no domain package, and each kind passes its error classes in.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from fastapi import Request, Response
from pydantic import BaseModel

from roadload_service.api.errors import ProblemError
from roadload_service.api.idempotency import Idempotency
from roadload_service.jobs.service import JobStateError


@contextmanager
def service_errors(
    not_found: type[Exception],
    invalid: type[Exception],
    invalid_title: str,
    *,
    not_found_status: int = 404,
) -> Iterator[None]:
    """Map a job kind's service errors to problems: missing 404, invalid 422, wrong state 409.

    Parameters
    ----------
    not_found, invalid : exception classes
        The kind's "no such row" and "invalid input" errors.
    invalid_title : str
        The title of the 422 problem (e.g. "Invalid campaign input").
    not_found_status : int, optional
        422 where the missing row is named in the request's body, not its URL.

    Raises
    ------
    ProblemError
        In place of the service's error; `JobStateError` (every kind's state errors derive
        from it) is a 409.
    """
    try:
        yield
    except not_found as exc:
        raise ProblemError(not_found_status, str(exc)) from None
    except invalid as exc:
        raise ProblemError(422, str(exc), title=invalid_title) from None
    except JobStateError as exc:
        raise ProblemError(409, str(exc)) from None


def accepted(
    idem: Idempotency, request: Request, out: BaseModel, route: str, **params: int
) -> Response:
    """Answer a job submission: 202 with the job's status and ``Location`` of route ``route``."""
    return idem.respond(202, out, str(request.url_for(route, **params).path))
